"""The `cdpr-mc` command line.

Exit codes: 0 success; 2 invalid config or usage (bad option, missing file, existing output
folder without --force, a folder the tool did not write, a folder in use by another process,
a study too large for this machine's memory); 1 runtime failure (the simulation, the
certification or a report failed; every sample lost); 130 interrupted (Ctrl-C). JAX is
imported inside the commands only.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
from pathlib import Path
from typing import Annotated

import typer
from pydantic import ValidationError

from cdpr_jax import bench as bench_mod
from cdpr_jax._cache import is_off
from cdpr_jax._xla_flags import disable_ynn_fusions, use_host_devices

from . import _interrupt as interrupt
from . import _run  # `_run.run_study` is looked up when a command runs (a test replaces it)
from . import _shipped as shipped
from ._config import ConfigError, load_config, load_yaml
from ._distributed import (
    LaunchError,
    distributed_montecarlo,
    gather_objects,
    initialize,
    launch_from_options,
)
from ._estimate import ResourceError, check_memory
from ._probe import estimate
from ._report import make_report
from ._run import (
    AllSamplesLost,
    certify_folder,
    check_certifiable,
    check_target,
    compute_mc,
    run_into,
)
from ._safety import FolderError
from ._schema import ClusterConfig
from ._sweep import run_sweep
from ._tune import run_tune

app = typer.Typer(
    name="cdpr-mc",
    help="Monte-Carlo uncertainty studies of cable-driven parallel robots (cdpr-jax).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

EXIT_OK, EXIT_RUNTIME, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


@app.callback()
def _every_command() -> None:
    # Ctrl-C is remembered, so that one swallowed where it landed still stops the command
    # before anything is put in place (experiments._interrupt)
    interrupt.install()


def _fail(message: str, code: int) -> None:
    typer.echo(message, err=True)
    raise typer.Exit(code)


def _status(message: str) -> None:
    typer.echo(f"cdpr-mc: {message}", err=True)


def _refusals():
    """The exceptions that refuse a command before (or instead of) any work: exit 2."""
    return (FolderError, FileExistsError, ResourceError)


def _load(config: Path, workspace: bool = True):
    try:
        return load_config(config, workspace=workspace)
    except ConfigError as exc:
        _fail(str(exc), EXIT_USAGE)


def _raw(config: Path):
    return load_yaml(config.read_text())


def _find_study(config: Path) -> Path:
    """The study file as given if it exists, else the shipped config of that name (said on
    stderr, `cdpr-mc configs` lists them); FileNotFoundError naming the shipped ones."""
    if config.exists():
        return config
    try:
        path = shipped.config_path(str(config))
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"{config}: no such file, and {exc}") from None
    _status(f"{config}: the shipped config {path}")
    return path


def _study(config: Path) -> Path:
    """`_find_study`, exit 2 if there is none."""
    try:
        return _find_study(config)
    except FileNotFoundError as exc:
        _fail(str(exc), EXIT_USAGE)


@app.command()
def validate(
    configs: Annotated[
        list[Path], typer.Argument(help="study YAML files or names of shipped configs")
    ],
    workspace: Annotated[
        bool, typer.Option(help="check the trajectory against the static workspace (JAX)")
    ] = True,
) -> None:
    """Validate study files; print every error as file:line: field.path: message."""
    bad = 0
    for given in configs:
        try:
            path = _find_study(given)
        except FileNotFoundError as exc:
            bad += 1
            typer.echo(str(exc), err=True)
            continue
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
    config: Annotated[Path, typer.Argument(help="study YAML file (or a shipped config's name)")],
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="result folder, a new one (required unless --dry-run)"),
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
    cluster: Annotated[str | None, typer.Option(help=CLUSTER_HELP + " (certification)")] = None,
    distributed: Annotated[
        str,
        typer.Option(
            help="one study over several processes: auto (explicit options, else srun / "
            "mpirun detected), on, off"
        ),
    ] = "auto",
    coordinator: Annotated[
        str | None, typer.Option(help="HOST:PORT of process 0 (a plain multi-process launch)")
    ] = None,
    num_processes: Annotated[int | None, typer.Option(help="processes of the launch")] = None,
    process_id: Annotated[int | None, typer.Option(help="this process, 0 .. N - 1")] = None,
) -> None:
    """Run one study: a single simulation, or a Monte-Carlo study if it has `montecarlo`.

    Started in several processes (srun, mpirun, or --coordinator/--num-processes/
    --process-id), a Monte-Carlo study is split over the devices of all of them and merged
    exactly; process 0 writes the result (docs/scaling.md)."""
    if out is None and not dry_run:
        _fail("Missing option '--out' / '-o' (the result folder).", EXIT_USAGE)
    config = _study(config)
    try:
        launch = launch_from_options(
            coordinator, num_processes, process_id, distributed=distributed
        )
    except LaunchError as exc:
        _fail(str(exc), EXIT_USAGE)
    _check_cluster(cluster)
    if launch is not None:
        if dry_run:
            _fail("--dry-run: runs in one process (drop the multi-process options)", EXIT_USAGE)
        _run_distributed(config, out, force, progress, cluster, launch)
        return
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
    _check_cluster(cluster, cfg.clusters)
    if cluster is not None and not (cfg.montecarlo and cfg.certification.enabled):
        _status("--cluster: this study certifies nothing (certification.enabled: false); unused")
        cluster = None
    try:
        # the cluster certifies only: its workers need no JAX
        with _maybe_cluster(cluster, cfg.clusters, jax_workers=False) as client:
            summary = run_into(
                out,
                lambda folder: _run.run_study(
                    cfg, folder, progress=progress, status=_status, cluster=client
                ),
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


CLUSTER_HELP = (
    "Dask cluster: local:N (N worker processes here), a scheduler address (tcp://host:port) "
    "or a name of the config's clusters section; default: this process"
)


def _check_cluster(spec: str | None, clusters=None) -> None:
    """Exit with 2 on a bad --cluster SPEC: its form only (``clusters=None``, before the
    config is read), or also the name among the config's clusters."""
    if spec is None:
        return
    from ._cluster import ClusterSpecError, check_submit_command, parse_cluster  # Dask

    try:
        kind, value = parse_cluster(spec, clusters)
        if kind == "jobqueue":
            check_submit_command(*value)
    except ClusterSpecError as exc:
        if clusters is not None or spec.startswith("local") or "://" in spec:
            _fail(str(exc), EXIT_USAGE)


def _maybe_cluster(spec: str | None, clusters=None, *, jax_workers: bool = True):
    """A Dask client for --cluster SPEC (closed on exit; checked by `_check_cluster`), or
    None without it. ``jax_workers``: the workers run JAX (a sweep's points); certification
    alone needs none."""
    if spec is None:
        return contextlib.nullcontext(None)
    from ._cluster import open_cluster  # deferred: Dask

    return open_cluster(spec, clusters or {}, echo=_status, jax_workers=jax_workers)


def _run_distributed(config: Path, out: Path, force: bool, progress: bool, cluster, launch):
    """`run` in one process of a multi-process launch (see `experiments._distributed`)."""
    import jax  # deferred: JAX

    try:
        initialize(launch)
    except Exception as exc:  # noqa: BLE001 - the runtime's own message says why
        _fail(f"--distributed: could not join the processes: {exc}", EXIT_USAGE)
    rank, size = jax.process_index(), jax.process_count()
    refused = None
    if rank == 0:
        try:
            check_target(out, force)
        except _refusals() as exc:
            refused = str(exc)
    cfg = _load(config)  # every process reads the same file: the same errors everywhere
    if cfg.sweep is not None:
        refused = refused or f"{config}: has a sweep block; use `cdpr-mc sweep`"
    elif cfg.montecarlo is None:
        refused = refused or f"{config}: a single run runs in one process (no montecarlo block)"
    if cluster is not None and rank == 0:
        from ._cluster import ClusterSpecError, parse_cluster  # deferred: Dask

        try:
            parse_cluster(cluster, cfg.clusters)
        except ClusterSpecError as exc:
            refused = refused or str(exc)
    refusals = [r for r in gather_objects(refused) if r]
    if refusals:
        _fail(refusals[0], EXIT_USAGE)
    _status(f"process {rank} of {size}: {len(jax.local_devices())} local device(s)")
    outcome: tuple[int, str] = (EXIT_OK, "")
    try:
        if rank == 0:
            with _maybe_cluster(cluster, cfg.clusters, jax_workers=False) as client:
                summary = run_into(
                    out,
                    lambda folder: _run.run_study(
                        cfg,
                        folder,
                        progress=progress,
                        status=_status,
                        engine=distributed_montecarlo,
                        cluster=client,
                    ),
                    force=force,
                    echo=_status,
                )
            lines = [f"wrote {out}"] + [f"  {k}: {v}" for k, v in summary.items()]
            outcome = (EXIT_OK, "\n".join(lines))
        else:
            compute_mc(cfg, progress=False, status=_status, engine=distributed_montecarlo)
    except KeyboardInterrupt:
        outcome = (EXIT_INTERRUPTED, f"interrupted (Ctrl-C): nothing was written to {out}")
    except _refusals() as exc:
        outcome = (EXIT_USAGE, str(exc))
    except (AllSamplesLost, LaunchError) as exc:
        outcome = (EXIT_RUNTIME, f"run failed: {exc}")
    except Exception as exc:  # noqa: BLE001 - the CLI reports any failure as exit 1
        outcome = (EXIT_RUNTIME, f"run failed: {type(exc).__name__}: {exc}")
    # the processes wait for process 0 to have written the result, and end together
    every = gather_objects(outcome)
    code, message = every[rank]
    if rank != 0 and code == EXIT_OK:
        code, message = every[0]
        if code == EXIT_OK:
            message = f"process {rank}: done; process 0 wrote {out}"
    if code != EXIT_OK:
        _fail(message, code)
    typer.echo(message)


def _dry_run(cfg, out: Path | None, force: bool) -> None:
    """`run --dry-run`: the checks and the estimate of a run, nothing written."""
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
    config: Annotated[
        Path, typer.Argument(help="study YAML file with a sweep block (or a shipped config's name)")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="sweep root folder")],
    progress: Annotated[bool, typer.Option(help="show progress bars")] = True,
    recompute: Annotated[
        bool,
        typer.Option(help="recompute the finished points whose config changed (else refused)"),
    ] = False,
    cluster: Annotated[str | None, typer.Option(help=CLUSTER_HELP)] = None,
    retries: Annotated[
        int, typer.Option(help="with --cluster: tries again of a point that raises")
    ] = 0,
) -> None:
    """Run every unfinished point of a sweep (a rerun skips the finished, unchanged points).

    With --cluster the points run as futures on the workers of a Dask cluster."""
    if retries < 0:
        _fail(f"--retries: must be >= 0, got {retries}", EXIT_USAGE)
    if retries and cluster is None:
        _fail(
            "--retries: only with --cluster (a point that raises in this process is not "
            "tried again: it stops the sweep, the finished points kept)",
            EXIT_USAGE,
        )
    config = _study(config)
    _check_cluster(cluster)
    cfg = _load(config)
    if cfg.sweep is None:
        _fail(f"{config}: has no sweep block; use `cdpr-mc run`", EXIT_USAGE)
    _check_cluster(cluster, cfg.clusters)
    try:
        with _maybe_cluster(cluster, cfg.clusters) as client:
            run_point = (
                functools.partial(_run.run_study, progress=progress, status=_status)
                if client is None
                # on a worker: no progress bar, its status lines in the worker's log
                else functools.partial(_run.run_study, progress=False, status=_status)
            )
            run_sweep(
                cfg,
                _raw(config),
                out,
                run_point,
                echo=typer.echo,
                recompute=recompute,
                client=client,
                retries=retries,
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
    config: Annotated[
        Path, typer.Argument(help="study YAML file with a tune block (or a shipped config's name)")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="result folder")],
    force: Annotated[bool, typer.Option(help="replace an existing result folder")] = False,
    progress: Annotated[bool, typer.Option(help="show progress bars")] = True,
) -> None:
    """Tune the controller settings of the `tune` block against its objective (optax on
    gradients through the simulator), compare on held-out samples, run the sensitivity."""
    config = _study(config)
    cfg = _load(config)
    if cfg.tune is None:
        _fail(f"{config}: has no tune block", EXIT_USAGE)
    raw = _raw(config)
    try:
        summary = run_into(
            out,
            lambda folder: run_tune(cfg, raw, folder, progress=progress, status=_status),
            force=force,
        )
    except KeyboardInterrupt:
        _fail(f"interrupted (Ctrl-C): nothing was written to {out}", EXIT_INTERRUPTED)
    except _refusals() as exc:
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
    cluster: Annotated[
        str | None,
        typer.Option(help=CLUSTER_HELP.replace("the config's", "the stored config's")),
    ] = None,
) -> None:
    """Re-verify the flagged steps of an existing Monte-Carlo result folder."""
    if n_jobs is not None and n_jobs < 1:
        _fail(f"--n-jobs: must be >= 1, got {n_jobs}", EXIT_USAGE)
    if n_jobs is not None and cluster is not None:
        _fail("--n-jobs: not with --cluster (the cluster's workers do the work)", EXIT_USAGE)
    _check_cluster(cluster)
    clusters = _stored_clusters(folder, cluster)
    _check_cluster(cluster, clusters)
    try:
        check_certifiable(folder)  # before a cluster is started for it
        with _maybe_cluster(cluster, clusters, jax_workers=False) as client:
            s = certify_folder(folder, n_jobs=n_jobs, echo=_status, cluster=client)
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


def _stored_clusters(folder: Path, spec: str | None) -> dict:
    """The clusters section of the config stored in a result folder's manifest (for
    `certify --cluster NAME`); a bad section exits with 2 and names the field."""
    if spec is None:
        return {}
    try:
        stored = json.loads((folder / "manifest.json").read_text()).get("config", {})
    except (OSError, ValueError):
        return {}
    out = {}
    for name, data in (stored.get("clusters") or {}).items():
        try:
            out[name] = ClusterConfig.model_validate(data)
        except ValidationError as exc:
            _fail(f"{folder / 'manifest.json'}: config.clusters.{name}: {exc}", EXIT_USAGE)
    return out


@app.command()
def report(folder: Annotated[Path, typer.Argument(help="result folder or sweep root")]) -> None:
    """Write report.md (figures beside it) and a self-contained report.html."""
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
def configs() -> None:
    """List the shipped study configs (`cdpr-mc run NAME`, `sweep NAME`, `tune NAME`) and the
    shipped robots (`robot: NAME` in a study config), with the folder they are read from."""

    def fields(path: Path) -> dict:
        data = load_yaml(path.read_text())
        return data if isinstance(data, dict) else {}

    names, robots = shipped.shipped_configs(), shipped.shipped_robots()
    width = max(map(len, [*names, *robots]), default=0)
    typer.echo(f"shipped study configs ({shipped.shipped_root()}):")
    for name in names:
        data = fields(shipped.config_path(name))
        command = "sweep" if "sweep" in data else "tune" if "tune" in data else "run"
        typer.echo(f"  {name:<{width}}  cdpr-mc {command:<5}  {data.get('description', '')}")
    typer.echo(f"shipped robots ({shipped.shipped_root() / shipped.ROBOTS}):")
    for name in robots:
        typer.echo(f"  {name:<{width}}  {fields(shipped.robot_path(name)).get('name', '')}")


@app.command()
def bench(json_output: Annotated[bool, typer.Option("--json", help="JSON output")] = False):
    """Throughput benchmark of the simulator (cdpr_jax.bench)."""
    code = bench_mod.main(json_output)
    raise typer.Exit(int(code or 0))


def _cpu_flags() -> None:
    """Before JAX starts: one XLA host device per core (the Monte-Carlo engine shards its
    samples over them) and no YNNPACK fusions (the measurements behind both are in
    `cdpr_jax._xla_flags`, which imports no JAX)."""
    use_host_devices()
    disable_ynn_fusions()


def _compilation_cache() -> None:
    """Before JAX starts: its persistent compilation cache, so that a second run of the same
    study compiles almost nothing. The folder is $CDPR_JAX_CACHE_DIR, else
    $XDG_CACHE_HOME/cdpr-jax/jax (~/.cache/cdpr-jax/jax); CDPR_JAX_CACHE_DIR=off turns the
    cache off. A JAX_COMPILATION_CACHE_DIR already set is left alone."""
    folder = os.environ.get("CDPR_JAX_CACHE_DIR")
    if is_off(folder):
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
