"""Running a validated study into a result folder: a single run, a Monte-Carlo study, and the
certification of its flagged steps. Layout of the folders: ``docs/experiments.md``."""

from __future__ import annotations

import functools
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

import cdpr_jax  # its names load on first use: JAX only when a run starts
import certify

from ._config import build, single_run_keys
from ._estimate import PROBE_ABOVE_SAMPLE_STEPS, check_memory
from ._figures import figure_position_error, figure_tension
from ._lock import folder_lock
from ._probe import estimate
from ._safety import (
    FolderError,
    check_output_path,
    check_replaceable,
    is_complete_result,
    is_ours,
    read_complete,
)
from ._schema import CertificationConfig, StudyConfig
from ._stats import proportion_ci
from ._store import (
    manifest_base,
    publish_folder,
    read_json,
    read_jsonl,
    read_table,
    resolved_dict,
    update_folder,
    write_json,
    write_jsonl,
    write_table,
)

__all__ = [
    "run_study",
    "run_into",
    "run_single",
    "run_mc",
    "certify_folder",
    "lost_samples",
    "AllSamplesLost",
]


class AllSamplesLost(RuntimeError):
    """Every sample of a study was lost (no equilibrium): there is nothing to report."""


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def cpu_count() -> int:
    """CPU cores this process may use."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


@functools.cache
def scalar_metrics() -> tuple[str, ...]:
    """The headline metrics' columns, in the engine's list order: those marked `headline` in
    `cdpr_jax.engine.metrics.METRICS` (imported on first use: importing experiments does not
    import JAX)."""
    from cdpr_jax.engine.metrics import headline_columns

    return tuple(c.name for c in headline_columns())


def __getattr__(name: str):
    if name == "SCALAR_METRICS":
        return scalar_metrics()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def check_target(out: Path, force: bool = False) -> Path:
    """Check, before any work, that ``out`` may receive a result: a new or empty folder, or
    with ``force`` a complete result of this tool holding only its own files.

    Raises:
        FolderError: never ``.``, an ancestor of the working folder, a link, a file, or a
            folder the tool did not write. FileExistsError: ``out`` holds a result and not
            ``force``.
    """
    out = check_output_path(out)
    if out.exists() and any(out.iterdir()):
        if not force:
            what = "a result of cdpr-mc" if is_complete_result(out) else "files"
            raise FileExistsError(
                f"{out}: exists and holds {what} (--force replaces a complete result of "
                "cdpr-mc, and nothing else)"
            )
        check_replaceable(out)
    return out


def run_into(
    out: Path,
    fn: Callable[[Path], dict[str, Any]],
    *,
    force: bool = False,
    echo: Callable[[str], None] | None = None,
):
    """Run ``fn(folder)`` in a temporary sibling of ``out`` and put it in place, holding the
    lock of ``out`` (`experiments._lock`) throughout.

    Raises FileExistsError or FolderError (see `check_target`), LockedError when another
    process writes into ``out``.
    """
    out = check_target(out, force)
    with folder_lock(out, "the result folder", echo=echo):
        check_target(out, force)
        return publish_folder(out, fn, replace=force, echo=echo)


def run_study(
    config: StudyConfig,
    folder: Path,
    *,
    progress: bool = True,
    status: Callable[[str], None] | None = None,
    engine: Callable | None = None,
    cluster=None,
) -> dict[str, Any]:
    """A single run (no ``montecarlo`` block) or a Monte-Carlo study, written into ``folder``.

    ``status`` receives a line at each stage (setup, compilation, run, certification);
    ``engine`` and ``cluster``: see `run_mc`.

    Raises:
        AllSamplesLost: every sample was lost (nothing is written).
        ResourceError: the study would not fit in memory (`experiments._estimate`).
    """
    if config.montecarlo is None:
        return run_single(config, folder, status=status)
    return run_mc(config, folder, progress=progress, status=status, engine=engine, cluster=cluster)


# ------------------------------------------------------------------ single run


def run_single(
    config: StudyConfig, folder: Path, *, status: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """``cdpr_jax.simulate`` of the study, and of its nominal case (no stiffness or
    measurement error) for the comparison of figure 1."""

    status = status or (lambda s: None)
    folder = Path(folder)
    b = build(config)
    status(
        f"single run: {b.settings.timing.n_inner} inner steps; compiling the step first "
        "(10-60 s on CPU) ..."
    )
    t0 = time.perf_counter()
    key_k, key_e, key_x = single_run_keys(config.seed)
    nominal_k = b.robot.stiffness if b.stiffness_assumed is None else b.stiffness_assumed
    stiffness = cdpr_jax.sample_stiffness(b.stiffness_model, key_k, b.real_nominal)
    schedule = cdpr_jax.command_schedule(b.robot, b.trajectory, b.settings, b.stiffness_assumed)
    offset = None
    if b.pose_error_model.active:  # its own key: the other draws stay those of the seed
        offset = cdpr_jax.initial_pose_offset(b.pose_error_model, key_x)
    common = dict(
        stiffness_assumed=b.stiffness_assumed,
        gains=b.gains,
        thresholds=b.thresholds,
        schedule=schedule,
    )
    res = cdpr_jax.simulate(
        b.robot,
        b.trajectory,
        b.settings,
        stiffness=stiffness,
        error_model=b.error_model,
        key=key_e,
        initial_offset=offset,
        **common,
    )
    uncertain = (
        b.stiffness_model.kind != "nominal"
        or b.error_model.distribution != "none"
        or offset is not None
    )
    lost = int(res.metrics.get("lost_steps", 0) or 0)
    if lost:
        err = np.asarray(res.timeseries["position_error_m"], dtype=float)
        t_lost = float(res.timeseries["t_s"].to_numpy()[np.argmax(~np.isfinite(err))])
        raise AllSamplesLost(
            f"the run was lost at t = {t_lost:.6g} s (no equilibrium of the platform found, "
            f"{lost} of {b.settings.timing.n_inner} inner periods lost); nothing was written"
        )
    if uncertain:
        status("the run without uncertainty ...")
    nominal = cdpr_jax.simulate(b.robot, b.trajectory, b.settings, **common) if uncertain else res
    elapsed = time.perf_counter() - t0
    write_json(folder / "metrics.json", res.metrics)
    write_json(folder / "metrics_nominal.json", nominal.metrics)
    write_table(folder / "events.parquet", res.events)
    if config.outputs.timeseries:
        write_table(folder / "timeseries.parquet", res.timeseries)
        if uncertain:
            write_table(folder / "timeseries_nominal.parquet", nominal.timeseries)
    if config.outputs.figures:
        figure_position_error(
            res.timeseries,
            nominal.timeseries if uncertain else None,
            folder / "fig1_position_error.png",
        )
        figure_tension(res.timeseries, folder / "fig2_cable1_tension.png", cable=1, t_max=3.0)
    manifest = manifest_base(config, kind="run")
    manifest.update(
        seed=config.seed,
        stiffness_N_per_m=np.asarray(stiffness).tolist(),
        stiffness_assumed_N_per_m=np.asarray(nominal_k).tolist(),
        initial_offset=None if offset is None else np.asarray(offset).tolist(),
        gains={"proportional_gain": b.gains[0], "velocity_gain": b.gains[1]},
        timings={"simulate_s": elapsed},
        n_events=len(res.events),
    )
    write_json(folder / "manifest.json", manifest)
    return {k: res.metrics[k] for k in scalar_metrics() if k in res.metrics}


# ------------------------------------------------------------------ Monte Carlo


def _run_montecarlo():
    fn = getattr(cdpr_jax, "run_montecarlo", None)
    if fn is None or not hasattr(cdpr_jax, "Study"):
        raise RuntimeError(
            "cdpr_jax.run_montecarlo / cdpr_jax.Study are not available in this version of "
            "cdpr_jax: Monte-Carlo studies cannot run yet (single runs can)"
        )
    return cdpr_jax, fn


def run_mc(
    config: StudyConfig,
    folder: Path,
    *,
    progress: bool = True,
    status: Callable[[str], None] | None = None,
    engine: Callable | None = None,
    cluster=None,
) -> dict[str, Any]:
    """``cdpr_jax.run_montecarlo`` of the study, then certification when enabled.

    Before it runs, the memory the study needs is estimated from its config (and, for a
    long study, from a short timed probe): a study that would not fit is refused with the
    estimate (`experiments._estimate`). ``engine``: a stand-in for ``run_montecarlo`` with
    its signature (`experiments._distributed.distributed_montecarlo` for a study over
    several processes: no probe then, and the kept records are certified after the run
    instead of streamed). ``cluster``: a Dask client whose workers certify (streamed beside
    the simulation, or the kept records after the run where nothing streams;
    `experiments._cluster`)."""
    status = status or (lambda s: None)
    cdpr_jax, _ = _run_montecarlo()
    folder = Path(folder)
    b = build(config)
    result, wall, est, stream, sink = _compute_mc(
        config, b, progress=progress, status=status, engine=engine, cluster=cluster
    )
    lost = lost_samples(result.per_sample)
    if lost["alive"] == 0:
        raise AllSamplesLost(f"{describe_lost(lost)}; nothing was written")
    if lost["lost"]:
        status(f"{describe_lost(lost)}; the statistics are over the {lost['alive']} others")
    write_mc_result(config, folder, result, wall, estimate=est.to_dict(), robot=b.robot)
    status("the run without uncertainty ...")
    _write_nominal(cdpr_jax, b, folder)
    summary = headline(result.per_sample)
    if stream is not None:
        summary["certification"] = _write_stream_certification(
            folder, config, stream, sink, wall_s=wall
        )
    elif config.certification.enabled:
        status("certifying the flagged steps ...")
        summary["certification"] = _certify_into(folder, config, warn=status, cluster=cluster)
    return summary


def compute_mc(
    config: StudyConfig,
    b=None,
    *,
    progress: bool = True,
    status: Callable[[str], None] | None = None,
    engine: Callable | None = None,
):
    """The Monte-Carlo result of a study, nothing written and nothing certified: (result,
    wall seconds, estimate). See `run_mc`."""
    result, wall, est, _, _ = _compute_mc(
        config, b, progress=progress, status=status, engine=engine, certify_stream=False
    )
    return result, wall, est


def _compute_mc(
    config: StudyConfig,
    b=None,
    *,
    progress: bool = True,
    status: Callable[[str], None] | None = None,
    engine: Callable | None = None,
    cluster=None,
    certify_stream: bool = True,
):
    """`compute_mc`, with the streamed certification when the config asks for it (and
    ``certify_stream``; on the workers of the Dask client ``cluster`` when given; not with
    a stand-in ``engine``, whose certification runs after the run on the kept records):
    (result, wall, estimate, stream result or None, sink or None)."""
    import jax  # deferred: JAX

    status = status or (lambda s: None)
    cdpr_jax, run_montecarlo = _run_montecarlo()
    b = b or build(config)
    mc = config.montecarlo
    est = estimate(config, probe=False, built=b)
    check_memory(est)
    if engine is None and mc.samples * est.steps >= PROBE_ABOVE_SAMPLE_STEPS:
        status(
            f"estimating time and memory: a probe of {est.block * est.devices} samples over "
            "one time chunk (it compiles a program of its own, 10-60 s) ..."
        )
        est = estimate(config, probe=True, built=b)
        check_memory(est)
        for line in est.lines():
            status(f"  {line}")
    where = f"{est.devices} device(s)"
    if jax.process_count() > 1:  # jax.distributed: this process's share of the devices
        where = (
            f"{est.devices} local device(s) of {jax.device_count()} in "
            f"{jax.process_count()} processes"
        )
    status(
        f"Monte Carlo: {mc.samples} samples x {est.steps} inner steps on {where}; setting up "
        "the start states and compiling the chunk program first (10-60 s on CPU) ..."
    )
    study = b.study()
    cc = config.certification
    sink = None
    if cc.enabled and cc.stream and certify_stream:
        if engine is not None:
            status(
                "certification: the kept records after the run (streaming needs the study "
                "in one process, not over several)"
            )
        else:
            sink = _StreamSink(cc, mc.seed, warn=status, cluster=cluster)
            where = "on the Dask cluster's" if cluster is not None else "in"
            status(
                f"certifying every flagged step beside the simulation, {where} "
                f"{sink.certifier.n_jobs} worker process(es)"
            )
    t0 = time.perf_counter()
    result = (engine or run_montecarlo)(
        study,
        mc.samples,
        jax.random.key(mc.seed),
        chunk_steps=mc.chunk_steps,
        trace_samples=tuple(mc.trace_samples),
        record_capacity=0 if sink is not None else mc.record_capacity,
        band_stride=mc.band_stride,
        progress=progress,
        **({"record_sink": sink} if sink is not None else {}),
    )
    wall = time.perf_counter() - t0
    stream = None
    if sink is not None:
        status("waiting for the certification of the last flagged steps ...")
        t_wait = time.perf_counter()
        stream = sink.finish()
        sink.wait_s = time.perf_counter() - t_wait
        result.records = (
            [stream.records.record(i) for i in range(len(stream.records))]
            if (stream.records is not None)
            else []
        )
        fc = result.flag_counts
        fc["records_kept"] = len(result.records)
        fc["records_dropped"] = int(fc.get("sink_dropped", 0))
    return result, wall, est, stream, sink


def _write_nominal(cdpr_jax, b, folder: Path) -> None:
    """The same trajectory without uncertainty (the real stiffness at its nominal, no
    measurement error): the reference line of the paper's figure 1 next to the Monte-Carlo
    bands."""
    k = b.robot.stiffness if b.stiffness_assumed is None else b.stiffness_assumed
    k = np.broadcast_to(np.asarray(k, dtype=float), (b.robot.n_cables,))
    nominal = cdpr_jax.simulate(
        b.robot,
        b.trajectory,
        b.settings,
        stiffness=b.real_nominal,
        stiffness_assumed=k,
        gains=b.gains,
        thresholds=b.thresholds,
    )
    ts = nominal.timeseries
    cols = ["t_s", "position_error_m"] + [c for c in ts.columns if c.startswith("tension_")]
    write_table(folder / "nominal.parquet", ts[cols])
    write_json(folder / "nominal_metrics.json", nominal.metrics)


def cable_rating(robot) -> dict[str, list]:
    """The robot's cable rating for a manifest: tension_min_N, tension_max_N per cable (an
    unbounded maximum is None: JSON has no infinity)."""
    top = [None if not math.isfinite(x) else float(x) for x in np.asarray(robot.tension_max)]
    return {"tension_min_N": np.asarray(robot.tension_min, float).tolist(), "tension_max_N": top}


def write_mc_result(
    config: StudyConfig, folder: Path, result, wall_s: float, *, estimate=None, robot=None
) -> None:
    """The tables, records and manifest of a Monte-Carlo result (see docs/experiments.md);
    ``robot``: the study's robot, whose cable rating the manifest records."""
    per_sample = result.per_sample.copy()
    if "unreliable" not in per_sample:
        per_sample["unreliable"] = False
    write_table(folder / "per_sample.parquet", per_sample)
    for name in ("bands", "optimal", "traces"):
        write_table(folder / f"{name}.parquet", getattr(result, name))
    write_table(folder / "summary.parquet", result.summary())
    write_jsonl(folder / "records.jsonl", [r.to_dict() for r in result.records])
    manifest = manifest_base(config, kind="montecarlo")
    manifest.update(
        seed=config.montecarlo.seed,
        samples=config.montecarlo.samples,
        flag_counts=dict(result.flag_counts),
        lost=lost_samples(per_sample),
        timings={**dict(result.timings), "wall_s": wall_s},
    )
    if estimate is not None:
        manifest["estimate"] = estimate
    if robot is not None:
        manifest["cable_rating"] = cable_rating(robot)
    write_json(folder / "manifest.json", manifest)


def lost_mask(per_sample):
    """Boolean array: the samples that were lost (no equilibrium found at some instant).

    From the ``lost`` column when the engine gives it, else from ``lost_steps``, else from a
    non-finite maximum position error."""
    n = len(per_sample)
    if "lost" in per_sample:
        return per_sample["lost"].to_numpy(dtype=bool)
    if "lost_steps" in per_sample:
        return per_sample["lost_steps"].to_numpy() > 0
    if "max_position_error_m" in per_sample:
        return ~np.isfinite(per_sample["max_position_error_m"].to_numpy(dtype=float))
    return np.zeros(n, dtype=bool)


def lost_samples(per_sample) -> dict[str, Any]:
    """How many samples were lost, and why: samples, lost, alive, reasons (reason -> count,
    from ``loss_reason``), first_lost_at_s (from ``lost_at_s``; None when unknown)."""
    lost = lost_mask(per_sample)
    n, k = len(per_sample), int(lost.sum())
    reasons: dict[str, int] = {}
    if k:
        if "loss_reason" in per_sample:
            for r in per_sample.loc[lost, "loss_reason"].astype(str):
                r = r or "unknown"
                reasons[r] = reasons.get(r, 0) + 1
        else:
            reasons["no_equilibrium"] = k
    first = None
    if k and "lost_at_s" in per_sample:
        t = per_sample.loc[lost, "lost_at_s"].to_numpy(dtype=float)
        if np.isfinite(t).any():
            first = float(np.nanmin(t))
    return {"samples": n, "lost": k, "alive": n - k, "reasons": reasons, "first_lost_at_s": first}


def describe_lost(lost: dict[str, Any]) -> str:
    """``3 of 6 samples lost (2 fold, 1 no_equilibrium; the first at t = 0.12 s)``."""
    n, k = lost["samples"], lost["lost"]
    head = f"all {n} samples lost" if k == n else f"{k} of {n} samples lost"
    why = ", ".join(f"{c} {r}" for r, c in sorted(lost["reasons"].items(), key=lambda x: -x[1]))
    if lost.get("first_lost_at_s") is not None:
        why += f"; the first at t = {lost['first_lost_at_s']:.6g} s"
    return f"{head} ({why})" if why else head


def headline(per_sample) -> dict[str, Any]:
    """Mean of each headline metric over the samples that were not lost (a sweep manifest's
    point summary), with the counts of alive and lost samples."""
    lost = lost_mask(per_sample)
    alive = per_sample[~lost]
    out: dict[str, Any] = {
        f"mean_{k}": float(alive[k].mean()) for k in scalar_metrics() if k in per_sample
    }
    out["samples_alive"] = int(len(alive))
    out["samples_lost"] = int(lost.sum())
    return out


# ------------------------------------------------------------------ certification


def certify_folder(
    folder: Path,
    config: StudyConfig | None = None,
    *,
    n_jobs: int | None = None,
    echo: Callable[[str], None] | None = None,
    cluster=None,
) -> dict[str, Any]:
    """Verify the flagged records of a complete Monte-Carlo result folder with
    ``certify.certify_batch`` (the fast pass, the ball-arithmetic path for what it leaves;
    on the workers of the Dask client ``cluster`` when given,
    `experiments._cluster.certify_on_cluster`), as one step: the folder is locked, the new
    files are made in a copy, and the copy takes the folder's place only when all is done (a
    failure leaves the folder as it was).

    Writes ``certificates.parquet`` and ``certification.json``, and in ``per_sample.parquet``
    the per-sample step counts, ``unreliable`` (a refuted step) and ``doubtful`` (a refuted
    or undecided step). Returns the summary.

    Raises:
        FolderError: not a complete Monte-Carlo result of this tool, or one whose flagged
            steps were all certified as it ran (`check_certifiable`). LockedError: another
            process writes into it.
    """
    folder = Path(folder)
    check_certifiable(folder)
    warn = echo or _stderr
    with folder_lock(folder, "the result folder", echo=echo):
        return update_folder(
            folder,
            lambda tmp: _certify_into(tmp, config, n_jobs=n_jobs, warn=warn, cluster=cluster),
            echo=echo,
        )


def check_certifiable(folder: Path) -> None:
    """What `certify_folder` may work on: a complete Monte-Carlo result of this tool whose
    certification, if any, was not streamed. A streamed certification verified every flagged
    step as the run computed them, while records.jsonl keeps only the refuted and undecided
    ones and a sample of the certified: certifying the folder again would replace that
    complete result with one of those few records (FolderError, nothing changed)."""
    folder = Path(folder)
    _check_result(folder, "certify", kinds=("montecarlo",))
    path = folder / "certification.json"
    done = read_json(path) if path.is_file() else {}
    if done.get("mode") == "stream":
        raise FolderError(
            f"{folder}: its {done.get('verified', '?')} flagged steps were certified as the run "
            f"computed them (certification.json, mode stream); records.jsonl keeps only "
            f"{done.get('records_kept', '?')} of them, so `cdpr-mc certify` would replace the "
            "complete certification with a partial one; nothing was changed (to verify "
            "them again, run the study again)"
        )


def _check_result(folder: Path, verb: str, kinds: tuple[str, ...]) -> None:
    if not folder.exists():
        raise FolderError(f"{folder}: no such folder")
    if not folder.is_dir():
        raise FolderError(f"{folder}: not a folder (a result folder of cdpr-mc is one)")
    if not is_complete_result(folder):
        if not (folder / "manifest.json").is_file():
            why = "no manifest.json"
        elif not is_ours(folder):
            why = "no owner marker .cdpr-mc: not written by this tool"
        else:
            why = "no _COMPLETE marker: the run or sweep did not finish (interrupted?)"
        raise FolderError(f"{folder}: not a complete result folder of cdpr-mc ({why})")
    missing = [f for f in read_complete(folder).get("files", []) if not (folder / f).is_file()]
    if missing:
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise FolderError(
            f"{folder}: a damaged result: {', '.join(missing[:5])}{more} missing (listed in "
            "_COMPLETE); it is left as it is"
        )
    kind = read_json(folder / "manifest.json").get("kind")
    if kind not in kinds:
        raise FolderError(
            f"{folder}: a {kind} result; `cdpr-mc {verb}` needs a {' or '.join(kinds)} result"
        )


def _certify_into(
    folder: Path,
    config: StudyConfig | None = None,
    *,
    n_jobs: int | None = None,
    warn: Callable[[str], None] = _stderr,
    cluster=None,
) -> dict[str, Any]:
    """The certification of a Monte-Carlo folder, written into that folder (see
    `certify_folder`); everything is read before anything is written."""
    import pandas as pd  # deferred: pandas is slow to import

    folder = Path(folder)
    manifest = read_json(folder / "manifest.json")
    if manifest.get("kind") != "montecarlo":
        raise FolderError(
            f"{folder}: not a Monte-Carlo result folder (kind {manifest.get('kind')})"
        )
    if config is None:
        # what certification needs of the stored config: its own block and the seed (the
        # study's robot file may have moved or changed since the run)
        stored = manifest.get("config", {})
        try:
            # a folder's records are certified after the run (never streamed here)
            stored_cc = {**(stored.get("certification") or {}), "stream": False}
            cc = CertificationConfig.model_validate(stored_cc)
        except ValidationError as exc:
            raise ValueError(f"{folder / 'manifest.json'}: config.certification: {exc}") from None
        mc_seed = (stored.get("montecarlo") or {}).get("seed", stored.get("seed", 0))
    else:
        cc = config.certification
        mc_seed = config.montecarlo.seed if config.montecarlo else config.seed
    per_sample = read_table(folder / "per_sample.parquet")
    records_path = folder / "records.jsonl"
    records = []
    for i, row in enumerate(read_jsonl(records_path), start=1):
        try:
            records.append(certify.StepRecord.from_dict(row))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(
                f"{records_path}: record {i}: not a flagged-step record ({exc})"
            ) from None
    n_all = len(records)
    # A record of a sample already lost before the step (no equilibrium was found: its start
    # pose is NaN, and the run counts its lost steps) holds no step to verify: such records
    # are counted, not sent to `certify`.
    candidates = [r for r in records if np.all(np.isfinite(r.position_start))]
    n_lost = n_all - len(candidates)
    n_cand = len(candidates)
    k = n_cand
    if cc.max_steps is not None:
        k = min(cc.max_steps, n_cand)
    elif cc.fraction is not None:
        k = min(n_cand, math.ceil(cc.fraction * n_cand))
    subset = k < n_cand
    if subset:
        rng = np.random.default_rng(mc_seed)
        idx = np.sort(rng.choice(n_cand, size=k, replace=False))
        chosen = [candidates[i] for i in idx]
    else:
        chosen = candidates
    requested = n_jobs or cc.n_jobs
    cpus = cpu_count()
    if cluster is None and requested > cpus:
        warn(
            f"certification: n_jobs = {requested} is more than the {cpus} CPU cores of this "
            f"machine; {cpus} worker processes are used"
        )
    jobs = max(1, min(requested, cpus, len(chosen)))
    t0 = time.perf_counter()
    if chosen:
        batch = certify.RecordBatch.from_records(chosen)
        opts = _certify_options(cc)
        if cluster is not None:
            from ._cluster import certify_on_cluster, n_workers  # deferred: Dask

            jobs = n_workers(cluster)
            chunk = opts.pop("chunk_size")
            res = certify_on_cluster(cluster, batch, opts, chunk_size=chunk)
        else:
            res = certify.certify_batch(batch, n_jobs=jobs, **opts)
        cols = res.columns()
        table = pd.DataFrame(cols)
        status_codes, flags, sids = res.status, res.flags, res.sample_id
        worker_s = float(np.sum(res.time_s))
    else:
        table = pd.DataFrame({"sample_id": [], "step_index": []})
        status_codes = np.zeros(0, dtype=np.int8)
        flags = sids = np.zeros(0, dtype=np.int64)
        worker_s = 0.0
    elapsed = time.perf_counter() - t0
    flag_counts = manifest.get("flag_counts", {})
    summary = _summary(
        status_codes,
        flags,
        sids,
        table["gap"].to_numpy(dtype=float) if "gap" in table else np.zeros(0),
        flagged=int(flag_counts.get("flagged_steps", n_all)),
        mode="folder",
        extra={
            "records_kept": n_all,
            "records_dropped": int(flag_counts.get("records_dropped", 0)),
            "records_lost": n_lost,
            "subset": subset,
            "seconds": elapsed,
            "worker_seconds": worker_s,
            "n_jobs": jobs,
        },
    )
    _write_certification(folder, config, manifest, per_sample, table, summary)
    return summary


def _certify_options(cc) -> dict[str, Any]:
    opts: dict[str, Any] = {"time_budget": cc.time_budget, "chunk_size": cc.chunk_size}
    if cc.pose_tolerance is not None:
        opts["pose_tolerance"] = cc.pose_tolerance
    return opts


def _summary(status, flags, sample_id, gaps, *, flagged, mode, extra) -> dict[str, Any]:
    """certification.json: counts by status, by flag kind and by sample, the refuted
    fraction with its exact interval, and the samples with a refuted / undecided step;
    all_verified: every flagged step was verified (those of samples lost before the step,
    records_lost, have nothing to verify)."""
    status = np.asarray(status, dtype=np.int8)
    n = int(status.size)
    counts = {name: int(np.sum(status == i)) for i, name in enumerate(certify.STATUS_NAMES)}
    by_sample = certify._batch.count_by_sample(status, sample_id)
    refuted = [int(i) for i in by_sample["sample_id"][by_sample["refuted"] > 0]]
    undecided = [int(i) for i in by_sample["sample_id"][by_sample["undecided"] > 0]]
    p, lo, hi = proportion_ci(counts["refuted"], n)
    gaps = np.asarray(gaps, dtype=float)
    return {
        "mode": mode,
        "flagged_steps": int(flagged),
        "verified": n,
        # a step of a sample lost before it (NaN start pose) has nothing to verify
        "all_verified": n + int(extra.get("records_lost", 0)) == int(flagged),
        **counts,
        "refuted_fraction": p,
        "refuted_fraction_ci95": [lo, hi],
        "by_flag": certify._batch.count_by_flag(status, flags),
        "samples_with_refuted": len(refuted),
        "samples_with_undecided": len(undecided),
        "max_gap": float(np.nanmax(gaps)) if np.isfinite(gaps).any() else math.nan,
        "unreliable_samples": refuted,
        "undecided_samples": undecided,
        **extra,
    }


def _write_certification(folder, config, manifest, per_sample, table, summary) -> None:
    """certificates.parquet, the per-sample counts (steps_certified / _refuted / _undecided,
    unreliable: a refuted step, doubtful: a refuted or undecided step), certification.json
    and the manifest's copy of the summary (without the sample lists)."""
    import pandas as pd  # deferred: pandas is slow to import

    status = table["status"].to_numpy() if "status" in table else np.zeros(0, dtype=object)
    sids = table["sample_id"].to_numpy() if "sample_id" in table else np.zeros(0)
    # which pass decided, and how the jumps before the periods were followed
    for key, col in (("by_method", "method"), ("jump_proofs", "jump_proof")):
        if col in table:
            counts = table[col][table[col] != ""].value_counts()
            summary[key] = {str(k): int(v) for k, v in sorted(counts.items())}
    for name in ("certified", "refuted", "undecided"):
        counts = pd.Series(sids[status == name]).value_counts()
        per_sample[f"steps_{name}"] = (
            per_sample["sample_id"].map(counts).fillna(0).astype(np.int64).to_numpy()
        )
    per_sample["unreliable"] = per_sample["sample_id"].isin(summary["unreliable_samples"])
    per_sample["doubtful"] = per_sample["unreliable"] | per_sample["sample_id"].isin(
        summary["undecided_samples"]
    )
    write_table(folder / "certificates.parquet", table)
    write_table(folder / "per_sample.parquet", per_sample)
    write_json(folder / "certification.json", summary)
    manifest["certification"] = {
        k: v for k, v in summary.items() if k not in ("unreliable_samples", "undecided_samples")
    }
    if config is not None:
        manifest["config"] = resolved_dict(config)
    write_json(folder / "manifest.json", manifest)


class _StreamSink:
    """The engine's record sink during a run: the records of samples already lost before
    the step (NaN start pose: nothing to verify) are counted, the rest go to a
    `certify.StreamCertifier` (loky processes here, or the workers of the Dask client
    ``cluster``)."""

    def __init__(self, cc, seed: int, warn: Callable[[str], None] = _stderr, cluster=None):
        cpus = cpu_count()
        executor = None
        if cluster is not None:
            from ._cluster import ClientExecutor  # deferred: Dask

            executor = ClientExecutor(cluster)  # its workers, not n_jobs
        elif cc.n_jobs > cpus:
            warn(
                f"certification: n_jobs = {cc.n_jobs} is more than the {cpus} CPU cores of "
                f"this machine; {cpus} worker processes are used"
            )
        opts = _certify_options(cc)
        self.certifier = certify.StreamCertifier(
            n_jobs=min(cc.n_jobs, cpus),
            executor=executor,
            chunk_size=opts.pop("chunk_size"),
            keep_certified=cc.keep_certified,
            seed=seed,
            **opts,
        )
        self.lost = 0

    def __call__(self, batch) -> None:
        fin = np.all(np.isfinite(batch.position_start), axis=1)
        self.lost += int(np.sum(~fin))
        if np.any(fin):
            self.certifier(batch if fin.all() else batch.take(np.flatnonzero(fin)))

    def finish(self):
        return self.certifier.finish()


def _write_stream_certification(folder: Path, config, stream, sink, *, wall_s: float):
    """The certification of a streamed run, written into its (new) folder."""
    import pandas as pd  # deferred: pandas is slow to import

    manifest = read_json(folder / "manifest.json")
    per_sample = read_table(folder / "per_sample.parquet")
    fc = manifest.get("flag_counts", {})
    table = pd.DataFrame(stream.columns)
    n_cert = stream.counts()["certified"]
    kept = len(stream.records) if stream.records is not None else 0
    summary = _summary(
        stream.status_codes(),
        stream.columns["flags"],
        stream.columns["sample_id"],
        stream.columns["gap"],
        flagged=int(fc.get("flagged_steps", len(table))),
        mode="stream",
        extra={
            "records_kept": kept,
            "records_kept_certified_sample": kept - (len(table) - n_cert),
            "records_dropped": int(fc.get("sink_dropped", 0)),
            "records_lost": sink.lost,
            "subset": False,
            "seconds": stream.seconds,
            "simulation_seconds": wall_s,
            # the certification's time after the simulation ended (0: it kept up)
            "seconds_after_simulation": getattr(sink, "wait_s", 0.0),
            "worker_seconds": stream.worker_seconds,
            "n_jobs": stream.n_jobs,
        },
    )
    _write_certification(folder, config, manifest, per_sample, table, summary)
    return summary
