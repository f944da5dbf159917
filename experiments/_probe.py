"""The probe of a Monte-Carlo study and its full estimate (`estimate`): a short timed run
of the study's own blocks, whose figures `experiments._estimate.extrapolate` scales to the
whole study (the model of the estimate: `experiments._estimate`).
"""

from __future__ import annotations

import math
from typing import Any

import cdpr_jax  # its names load on first use

from ._config import build
from ._estimate import WHOLE_STUDY_CHUNKS, Estimate, extrapolate, layout, schedule_bytes

__all__ = ["estimate", "run_probe"]


def run_probe(config, built=None) -> dict[str, Any]:
    """A short timed run of the study through ``cdpr_jax.run_montecarlo``: one block of the
    study's per-device size over one time chunk (the whole study when it is short), no
    progress bar. Returns its figures (samples, steps, compile_s, setup_s, run_s,
    sample_steps_per_s, chunk_memory_bytes, schedule_bytes)."""
    import jax  # deferred: JAX (the module imports none)

    b = built or build(config)
    mc = config.montecarlo
    n_dev = len(jax.local_devices())
    lay = layout(config, n_dev)
    ratio = lay["ratio"]
    if lay["steps"] <= WHOLE_STUDY_CHUNKS * mc.chunk_steps:
        settings, steps = b.settings, lay["steps"]
    else:
        steps = math.ceil(mc.chunk_steps / ratio) * ratio
        settings = b.settings.replace(duration=steps * config.controller.dt2)
    n_probe = min(mc.samples, lay["block"] * n_dev)
    study = b.study(settings)
    res = cdpr_jax.run_montecarlo(
        study,
        n_probe,
        jax.random.key(mc.seed),
        chunk_steps=min(mc.chunk_steps, steps),
        trace_samples=tuple(i for i in mc.trace_samples if i < n_probe),
        record_capacity=mc.record_capacity,
        band_stride=mc.band_stride,
        progress=False,
    )
    t = dict(res.timings)
    return {
        "samples": n_probe,
        "steps": steps,
        "compile_s": float(t.get("compile_s", 0.0)),
        "setup_s": float(t.get("setup_s", 0.0)),
        "run_s": float(t.get("run_s", 0.0)),
        "sample_steps_per_s": float(t.get("sample_steps_per_s", 0.0)),
        "chunk_memory_bytes": dict(t.get("chunk_memory_bytes", {})),
        "schedule_bytes": schedule_bytes(steps, ratio, b.robot.n_cables, n_dev),
    }


def estimate(config, *, probe: bool = True, built=None) -> Estimate:
    """The memory and time estimate of a Monte-Carlo study (see the module docstring);
    ``probe=False``: memory only, from the config (no compilation)."""
    import jax  # deferred: JAX

    b = built or build(config)
    n_dev = len(jax.local_devices())
    figures = run_probe(config, b) if probe else None
    return extrapolate(config, b.robot.n_cables, n_dev, figures)
