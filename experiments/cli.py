"""The `cdpr-mc` command line.

Exit codes: 0 success; 2 invalid config or usage (bad option, missing file, existing output
folder without --force, a folder the tool did not write, a folder in use by another process,
a study too large for this machine's memory); 1 runtime failure (the simulation, the
certification or a report failed; every sample lost); 130 interrupted (Ctrl-C). JAX is
imported inside the commands only.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(
    name="cdpr-mc",
    help="Monte-Carlo uncertainty studies of cable-driven parallel robots (cdpr-jax).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

EXIT_OK, EXIT_RUNTIME, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def _fail(message: str, code: int) -> None:
    typer.echo(message, err=True)
    raise typer.Exit(code)


def _status(message: str) -> None:
    typer.echo(f"cdpr-mc: {message}", err=True)


def _refusals():
    """The exceptions that refuse a command before (or instead of) any work: exit 2."""
    from ._estimate import ResourceError
    from ._safety import FolderError

    return (FolderError, FileExistsError, ResourceError)


def _load(config: Path, workspace: bool = True):
    from ._config import ConfigError, load_config

    try:
        return load_config(config, workspace=workspace)
    except ConfigError as exc:
        _fail(str(exc), EXIT_USAGE)


def _raw(config: Path):
    import yaml

    return yaml.safe_load(config.read_text())


@app.command()
def validate(
    configs: Annotated[list[Path], typer.Argument(help="study YAML files")],
    workspace: Annotated[
        bool, typer.Option(help="check the trajectory against the static workspace (JAX)")
    ] = True,
) -> None:
    """Validate study files; print every error as file:line: field.path: message."""
    from ._config import ConfigError, load_config

    bad = 0
    for path in configs:
        try:
            load_config(path, workspace=workspace)
            typer.echo(f"{path}: ok")
        except ConfigError as exc:
            bad += 1
            typer.echo(str(exc), err=True)
        except Exception as exc:  # noqa: BLE001 - one file's failure must not stop the others
            bad += 1
            typer.echo(f"{path}: cannot be checked: {type(exc).__name__}: {exc}", err=True)
    if bad:
        raise typer.Exit(EXIT_USAGE)


@app.command()
def run(
    config: Annotated[Path, typer.Argument(help="study YAML file")],
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="result folder (a new one)")
    ] = None,
    force: Annotated[
        bool, typer.Option(help="replace an existing complete result of cdpr-mc (only that)")
    ] = False,
    progress: Annotated[bool, typer.Option(help="show a progress bar")] = True,
    dry_run: Annotated[
        bool,
        typer.Option(
            "--dry-run", help="validate, estimate memory and time (a short timed probe), stop"
        ),
    ] = False,
) -> None:
    """Run one study: a single simulation, or a Monte-Carlo study if it has `montecarlo`."""
    from ._run import AllSamplesLost, check_target, run_into, run_study

    if out is None and not dry_run:
        _fail("Missing option '--out' / '-o' (the result folder).", EXIT_USAGE)
    if out is not None:
        try:
            check_target(out, force)  # before anything, validation included
        except _refusals() as exc:
            _fail(str(exc), EXIT_USAGE)
    cfg = _load(config)
    if cfg.sweep is not None:
        _fail(f"{config}: has a sweep block; use `cdpr-mc sweep`", EXIT_USAGE)
    if dry_run:
        _dry_run(cfg, out, force)
        return
    try:
        summary = run_into(
            out,
            lambda folder: run_study(cfg, folder, progress=progress, status=_status),
            force=force,
            echo=_status,
        )
    except KeyboardInterrupt:
        _fail(
            f"interrupted (Ctrl-C): nothing was written to {out} (its temporary folder was "
            "removed); run the command again to start over",
            EXIT_INTERRUPTED,
        )
    except _refusals() as exc:
        _fail(str(exc), EXIT_USAGE)
    except AllSamplesLost as exc:
        _fail(f"run failed: {exc}", EXIT_RUNTIME)
    except Exception as exc:  # noqa: BLE001 - the CLI reports any failure as exit 1
        _fail(f"run failed: {type(exc).__name__}: {exc}", EXIT_RUNTIME)
    typer.echo(f"wrote {out}")
    for k, v in summary.items():
        typer.echo(f"  {k}: {v}")


def _dry_run(cfg, out: Path | None, force: bool) -> None:
    """`run --dry-run`: the checks and the estimate of a run, nothing written."""
    from ._estimate import check_memory, estimate
    from ._run import check_target

    try:
        if out is not None:
            check_target(out, force)
            typer.echo(f"{out}: may receive the result")
        if cfg.montecarlo is None:
            typer.echo(
                f"single run: {round(cfg.duration / cfg.controller.dt2)} inner steps (one "
                "compilation of 10-60 s, then seconds); nothing to estimate"
            )
            return
        _status("estimating: a short timed probe of the study (it compiles first, 10-60 s) ...")
        est = estimate(cfg, probe=True)
        for line in est.lines():
            typer.echo(line)
        check_memory(est)
    except KeyboardInterrupt:
        _fail("interrupted (Ctrl-C); nothing was written", EXIT_INTERRUPTED)
    except _refusals() as exc:
        _fail(str(exc), EXIT_USAGE)
    typer.echo("dry run: nothing was written")


@app.command()
def sweep(
    config: Annotated[Path, typer.Argument(help="study YAML file with a sweep block")],
    out: Annotated[Path, typer.Option("--out", "-o", help="sweep root folder")],
    progress: Annotated[bool, typer.Option(help="show progress bars")] = True,
    recompute: Annotated[
        bool,
        typer.Option(help="recompute the finished points whose config changed (else refused)"),
    ] = False,
) -> None:
    """Run every unfinished point of a sweep (a rerun skips the finished, unchanged points)."""
    from ._run import run_study
    from ._sweep import run_sweep

    cfg = _load(config)
    if cfg.sweep is None:
        _fail(f"{config}: has no sweep block; use `cdpr-mc run`", EXIT_USAGE)
    try:
        run_sweep(
            cfg,
            _raw(config),
            out,
            lambda c, folder: run_study(c, folder, progress=progress, status=_status),
            echo=typer.echo,
            recompute=recompute,
        )
    except KeyboardInterrupt:
        _fail(
            f"interrupted (Ctrl-C): the finished points are kept in {out}; run the same "
            "command again to resume",
            EXIT_INTERRUPTED,
        )
    except _refusals() as exc:
        _fail(str(exc), EXIT_USAGE)
    except Exception as exc:  # noqa: BLE001
        _fail(f"sweep failed: {type(exc).__name__}: {exc}", EXIT_RUNTIME)
    typer.echo(f"wrote {out}")


@app.command()
def tune(
    config: Annotated[Path, typer.Argument(help="study YAML file with a tune block")],
    out: Annotated[Path, typer.Option("--out", "-o", help="result folder")],
    force: Annotated[bool, typer.Option(help="replace an existing result folder")] = False,
    progress: Annotated[bool, typer.Option(help="show progress bars")] = True,
) -> None:
    """Tune the controller settings of the `tune` block against its objective (optax on
    gradients through the simulator), compare on held-out samples, run the sensitivity."""
    from ._run import run_into
    from ._tune import run_tune

    cfg = _load(config)
    if cfg.tune is None:
        _fail(f"{config}: has no tune block", EXIT_USAGE)
    raw = _raw(config)
    try:
        summary = run_into(
            out, lambda folder: run_tune(cfg, raw, folder, progress=progress), force=force
        )
    except FileExistsError as exc:
        _fail(str(exc), EXIT_USAGE)
    except Exception as exc:  # noqa: BLE001 - the CLI reports any failure as exit 1
        _fail(f"tune failed: {type(exc).__name__}: {exc}", EXIT_RUNTIME)
    typer.echo(f"wrote {out}")
    for k, v in summary.items():
        typer.echo(f"  {k}: {v}")


@app.command()
def certify(
    folder: Annotated[Path, typer.Argument(help="Monte-Carlo result folder")],
    n_jobs: Annotated[
        int | None, typer.Option(help="worker processes (at most the CPU count)")
    ] = None,
) -> None:
    """Re-verify the flagged steps of an existing Monte-Carlo result folder."""
    from ._run import certify_folder

    if n_jobs is not None and n_jobs < 1:
        _fail(f"--n-jobs: must be >= 1, got {n_jobs}", EXIT_USAGE)
    try:
        s = certify_folder(folder, n_jobs=n_jobs, echo=_status)
    except KeyboardInterrupt:
        _fail(f"interrupted (Ctrl-C): {folder} is left as it was", EXIT_INTERRUPTED)
    except _refusals() as exc:
        _fail(str(exc), EXIT_USAGE)
    except Exception as exc:  # noqa: BLE001
        _fail(
            f"certify failed ({folder} is left as it was): {type(exc).__name__}: {exc}",
            EXIT_RUNTIME,
        )
    typer.echo(
        f"{s['verified']} steps verified: {s['certified']} certified, {s['refuted']} refuted, "
        f"{s['undecided']} undecided"
        + (
            f" ({s['records_lost']} records of lost samples not verified)"
            if s["records_lost"]
            else ""
        )
    )


@app.command()
def report(folder: Annotated[Path, typer.Argument(help="result folder or sweep root")]) -> None:
    """Write report.md (figures beside it) and a self-contained report.html."""
    from ._report import make_report

    try:
        md, page = make_report(folder, echo=_status)
    except KeyboardInterrupt:
        _fail(f"interrupted (Ctrl-C): {folder} is left as it was", EXIT_INTERRUPTED)
    except _refusals() as exc:
        _fail(str(exc), EXIT_USAGE)
    except Exception as exc:  # noqa: BLE001
        _fail(
            f"report failed ({folder} is left as it was): {type(exc).__name__}: {exc}", EXIT_RUNTIME
        )
    typer.echo(f"wrote {md} and {page}")


@app.command()
def bench(json_output: Annotated[bool, typer.Option("--json", help="JSON output")] = False):
    """Throughput benchmark of the simulator (cdpr_jax.bench)."""
    try:
        from cdpr_jax import bench as bench_mod
    except ImportError:
        _fail("cdpr_jax.bench is not available in this version of cdpr_jax", EXIT_RUNTIME)
    code = bench_mod.main(json_output)
    raise typer.Exit(int(code or 0))


def _cpu_flags() -> None:
    """Before JAX starts: one XLA host device per core (the Monte-Carlo engine shards its
    samples over them) and no YNNPACK fusions; the measurements behind both are in
    cdpr_jax/_xla_flags.py (not imported here: it would import JAX and slow --help down)."""
    flags = os.environ.get("XLA_FLAGS", "")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if "--xla_force_host_platform_device_count" not in flags:
        flags += f" --xla_force_host_platform_device_count={max(1, cores or 1)}"
    if "--xla_cpu_experimental_ynn_fusion_type" not in flags:
        flags += " --xla_cpu_experimental_ynn_fusion_type="
    os.environ["XLA_FLAGS"] = flags.strip()


def _compilation_cache() -> None:
    """Before JAX starts: its persistent compilation cache, so that a second run of the same
    study compiles almost nothing. The folder is $CDPR_JAX_CACHE_DIR, else
    $XDG_CACHE_HOME/cdpr-jax/jax (~/.cache/cdpr-jax/jax); CDPR_JAX_CACHE_DIR=off turns the
    cache off. A JAX_COMPILATION_CACHE_DIR already set is left alone."""
    folder = os.environ.get("CDPR_JAX_CACHE_DIR")
    if folder is not None and folder.strip().lower() in ("off", "none", "0", "false", ""):
        return
    if folder is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        folder = os.path.join(base, "cdpr-jax", "jax")
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.expanduser(folder))
    # every program, not only those that took over a second to compile (cdpr_jax._cache)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")


def main() -> None:
    """Entry point of the `cdpr-mc` script."""
    _cpu_flags()
    _compilation_cache()
    app()


if __name__ == "__main__":
    main()
