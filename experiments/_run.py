"""Running a validated study into a result folder: a single run, a Monte-Carlo study, and the
certification of its flagged steps. Layout of the folders: ``docs/experiments.md``."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ._config import build, resolved_dict
from ._schema import StudyConfig
from ._store import manifest_base, publish_folder, read_json, write_json, write_jsonl, write_table

__all__ = ["run_study", "run_into", "run_single", "run_mc", "certify_folder"]

SCALAR_METRICS = (
    "max_position_error_m",
    "mean_position_error_m",
    "max_tension_deviation_N",
    "mean_tension_deviation_N",
    "max_tension_deviation_pct",
    "mean_tension_deviation_pct",
    "configuration_changes",
)


def run_into(out: Path, fn: Callable[[Path], dict[str, Any]], *, force: bool = False):
    """Run ``fn(folder)`` in a temporary sibling of ``out`` and move it into place.

    Raises FileExistsError when ``out`` exists and is not empty (unless ``force``).
    """
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not force:
        raise FileExistsError(f"{out}: exists and is not empty (use --force to replace it)")
    return publish_folder(out, fn)


def run_study(config: StudyConfig, folder: Path, *, progress: bool = True) -> dict[str, Any]:
    """A single run (no ``montecarlo`` block) or a Monte-Carlo study, written into ``folder``."""
    if config.montecarlo is None:
        return run_single(config, folder)
    return run_mc(config, folder, progress=progress)


# ------------------------------------------------------------------ single run


def run_single(config: StudyConfig, folder: Path) -> dict[str, Any]:
    """``cdpr_jax.simulate`` of the study, and of its nominal case (no stiffness or
    measurement error) for the comparison of figure 1."""
    import jax
    import numpy as np

    import cdpr_jax

    from ._figures import figure_position_error, figure_tension

    folder = Path(folder)
    b = build(config)
    t0 = time.perf_counter()
    key_k, key_e = jax.random.split(jax.random.key(config.seed))
    nominal_k = b.robot.stiffness if b.stiffness_assumed is None else b.stiffness_assumed
    stiffness = cdpr_jax.sample_stiffness(b.stiffness_model, key_k, nominal_k)
    schedule = cdpr_jax.command_schedule(b.robot, b.trajectory, b.settings, b.stiffness_assumed)
    offset = None
    if b.pose_error_model.active:  # its own key: the other draws stay those of the seed
        key_x = jax.random.fold_in(jax.random.key(config.seed), 2)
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
    return {k: res.metrics[k] for k in SCALAR_METRICS if k in res.metrics}


# ------------------------------------------------------------------ Monte Carlo


def _run_montecarlo():
    import cdpr_jax

    fn = getattr(cdpr_jax, "run_montecarlo", None)
    if fn is None or not hasattr(cdpr_jax, "Study"):
        raise RuntimeError(
            "cdpr_jax.run_montecarlo / cdpr_jax.Study are not available in this version of "
            "cdpr_jax: Monte-Carlo studies cannot run yet (single runs can)"
        )
    return cdpr_jax, fn


def run_mc(config: StudyConfig, folder: Path, *, progress: bool = True) -> dict[str, Any]:
    """``cdpr_jax.run_montecarlo`` of the study, then certification when enabled."""
    import jax

    cdpr_jax, run_montecarlo = _run_montecarlo()
    folder = Path(folder)
    b = build(config)
    mc = config.montecarlo
    study = cdpr_jax.Study(
        b.robot,
        b.trajectory,
        b.settings,
        b.stiffness_model,
        b.error_model,
        gains=b.gains,
        thresholds=b.thresholds,
        stiffness_assumed=b.stiffness_assumed,
        initial_pose_error=b.pose_error_model,
    )
    t0 = time.perf_counter()
    result = run_montecarlo(
        study,
        mc.samples,
        jax.random.key(mc.seed),
        chunk_steps=mc.chunk_steps,
        trace_samples=tuple(mc.trace_samples),
        record_capacity=mc.record_capacity,
        band_stride=mc.band_stride,
        progress=progress,
    )
    wall = time.perf_counter() - t0
    write_mc_result(config, folder, result, wall)
    _write_nominal(cdpr_jax, b, folder)
    summary = headline(result.per_sample)
    if config.certification.enabled:
        summary["certification"] = certify_folder(folder, config)
    return summary


def _write_nominal(cdpr_jax, b, folder: Path) -> None:
    """The same trajectory without uncertainty (real stiffness = assumed, no measurement
    error): the reference line of the paper's figure 1 next to the Monte-Carlo bands."""
    import numpy as np

    k = b.robot.stiffness if b.stiffness_assumed is None else b.stiffness_assumed
    k = np.broadcast_to(np.asarray(k, dtype=float), (b.robot.n_cables,))
    nominal = cdpr_jax.simulate(
        b.robot,
        b.trajectory,
        b.settings,
        stiffness=k,
        stiffness_assumed=k,
        gains=b.gains,
        thresholds=b.thresholds,
    )
    ts = nominal.timeseries
    cols = ["t_s", "position_error_m"] + [c for c in ts.columns if c.startswith("tension_")]
    write_table(folder / "nominal.parquet", ts[cols])
    write_json(folder / "nominal_metrics.json", nominal.metrics)


def write_mc_result(config: StudyConfig, folder: Path, result, wall_s: float) -> None:
    """The tables, records and manifest of a Monte-Carlo result (see docs/experiments.md)."""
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
        timings={**dict(result.timings), "wall_s": wall_s},
    )
    write_json(folder / "manifest.json", manifest)


def headline(per_sample) -> dict[str, Any]:
    """Mean of each headline metric over the samples (a sweep manifest's point summary)."""
    return {f"mean_{k}": float(per_sample[k].mean()) for k in SCALAR_METRICS if k in per_sample}


# ------------------------------------------------------------------ certification


def certify_folder(
    folder: Path, config: StudyConfig | None = None, *, n_jobs: int | None = None
) -> dict[str, Any]:
    """Verify the flagged records of a Monte-Carlo folder with ``certify.verify_steps``.

    Writes ``certificates.parquet`` and ``certification.json``, and marks the samples with a
    refuted step as ``unreliable`` in ``per_sample.parquet``. Returns the summary.
    """
    import numpy as np
    import pandas as pd

    import certify

    from ._config import validate_data
    from ._stats import clopper_pearson

    folder = Path(folder)
    manifest = read_json(folder / "manifest.json")
    if manifest.get("kind") != "montecarlo":
        raise ValueError(f"{folder}: not a Monte-Carlo result folder (kind {manifest.get('kind')})")
    if config is None:
        config = validate_data(manifest["config"], str(folder / "manifest.json"), workspace=False)
    cc = config.certification
    lines = (folder / "records.jsonl").read_text().splitlines()
    records = [certify.StepRecord.from_dict(_json(line)) for line in lines if line.strip()]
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
        rng = np.random.default_rng(config.montecarlo.seed if config.montecarlo else config.seed)
        idx = np.sort(rng.choice(n_cand, size=k, replace=False))
        chosen = [candidates[i] for i in idx]
    else:
        chosen = candidates
    opts = {} if cc.pose_tolerance is None else {"pose_tolerance": cc.pose_tolerance}
    t0 = time.perf_counter()
    certs = certify.verify_steps(chosen, n_jobs=n_jobs or cc.n_jobs, **opts) if chosen else []
    elapsed = time.perf_counter() - t0
    rows = [c.to_dict() for c in certs]
    table = pd.DataFrame(rows) if rows else pd.DataFrame({"sample_id": [], "step_index": []})
    write_table(folder / "certificates.parquet", table)
    status = [c.status for c in certs]
    counts = {s: status.count(s) for s in (certify.CERTIFIED, certify.REFUTED, certify.UNDECIDED)}
    refuted = sorted({c.sample_id for c in certs if c.status == certify.REFUTED})
    p, lo, hi = clopper_pearson(counts[certify.REFUTED], len(certs))
    gaps = np.array([c.gap for c in certs], dtype=float)
    flag_counts = manifest.get("flag_counts", {})
    summary = {
        "flagged_steps": int(flag_counts.get("flagged_steps", n_all)),
        "records_kept": n_all,
        "records_dropped": int(flag_counts.get("records_dropped", 0)),
        "records_lost": n_lost,
        "verified": len(certs),
        "subset": subset,
        "certified": counts[certify.CERTIFIED],
        "refuted": counts[certify.REFUTED],
        "undecided": counts[certify.UNDECIDED],
        "refuted_fraction": p,
        "refuted_fraction_ci95": [lo, hi],
        "max_gap": float(np.nanmax(gaps)) if np.isfinite(gaps).any() else math.nan,
        "unreliable_samples": refuted,
        "seconds": elapsed,
        "n_jobs": n_jobs or cc.n_jobs,
    }
    per_sample = pd.read_parquet(folder / "per_sample.parquet")
    per_sample["unreliable"] = per_sample["sample_id"].isin(refuted)
    write_table(folder / "per_sample.parquet", per_sample)
    write_json(folder / "certification.json", summary)
    manifest["certification"] = {k: v for k, v in summary.items() if k != "unreliable_samples"}
    manifest["config"] = resolved_dict(config)
    write_json(folder / "manifest.json", manifest)
    return summary


def _json(line: str) -> dict[str, Any]:
    import json

    return json.loads(line)
