"""Per-run metrics, accumulated on the fly so that the Monte-Carlo engine never stores a
trajectory: the same accumulator serves `simulate` and `run_montecarlo`.

Definitions (over the end states of all inner periods, t = dt2 .. duration):

- max/mean_position_error_m: |p(t) - p_d(t)|, desired position p_d of the trajectory.
- max/mean_orientation_error_rad: rotation angle of R_d(t)^T R(t).
- max/mean_tension_deviation_N: |tau_i(t) - tau*_i(t)| over every cable and period, tau* the
  optimal (minimum-norm, bounded) tensions at the desired pose at t.
- max/mean_tension_deviation_pct: the same relative to tau*_i(t), in % (cables with tau* = 0
  are left out).
- slack_fraction (per cable): fraction of the duration the cable is slack (event times
  inside periods included).
- configuration_changes: number of cable-configuration changes (each cable's change counts;
  at most one per cable and inner period, the first, is counted and located).
- not_converged_steps, flagged_steps: periods whose FK missed its tolerance / were flagged.
- lost_steps: periods whose pose is not finite: the FK found no equilibrium on the platform's
  branch from the previous pose (see `SolverOptions.branch_radius`), after which the run
  is lost and its maxima are NaN. A lost sample is reported, never averaged in silently:
  lost (bool), lost_at_s (end of the period where it was lost, nan: never), loss_reason
  ("no_equilibrium", "fold", "" when not lost) and loss_distance_m (distance from the last
  pose of the nearest equilibrium found, nan: none found).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

__all__ = ["MetricAccumulator", "init_metrics", "update_metrics", "finalize_metrics"]


class MetricAccumulator(NamedTuple):
    steps: jnp.ndarray
    max_position_error: jnp.ndarray
    sum_position_error: jnp.ndarray
    max_orientation_error: jnp.ndarray
    sum_orientation_error: jnp.ndarray
    max_tension_deviation: jnp.ndarray
    sum_tension_deviation: jnp.ndarray
    max_tension_deviation_pct: jnp.ndarray
    sum_tension_deviation_pct: jnp.ndarray
    count_tension_deviation_pct: jnp.ndarray
    max_tension_deviation_cable: jnp.ndarray  # (m,)
    slack_time: jnp.ndarray  # (m,)
    changes: jnp.ndarray  # (m,)
    not_converged: jnp.ndarray
    flagged: jnp.ndarray
    lost: jnp.ndarray
    loss_reason: jnp.ndarray  # the reason code of the period where the sample was lost
    loss_distance: jnp.ndarray  # m


def init_metrics(n_samples: int, m: int) -> MetricAccumulator:
    z = jnp.zeros((n_samples,))
    zi = jnp.zeros((n_samples,), jnp.int64)
    return MetricAccumulator(
        zi,
        z,
        z,
        z,
        z,
        z,
        z,
        z,
        z,
        zi,
        jnp.zeros((n_samples, m)),
        jnp.zeros((n_samples, m)),
        jnp.zeros((n_samples, m), jnp.int64),
        zi,
        zi,
        zi,
        zi,
        jnp.full((n_samples,), jnp.nan),
    )


def update_metrics(acc: MetricAccumulator, out) -> MetricAccumulator:
    """Fold one period's `StepOutput` (leading sample axis) into the accumulator."""
    pct = out.tension_deviation_pct
    valid = ~jnp.isnan(pct)
    # cables with tau* = 0 are left out; a lost sample (NaN tensions) makes its figures NaN
    pct0 = jnp.where(jnp.isnan(out.tension_deviation), jnp.nan, jnp.where(valid, pct, 0.0))
    return MetricAccumulator(
        steps=acc.steps + 1,
        max_position_error=jnp.maximum(acc.max_position_error, out.position_error),
        sum_position_error=acc.sum_position_error + out.position_error,
        max_orientation_error=jnp.maximum(acc.max_orientation_error, out.orientation_error),
        sum_orientation_error=acc.sum_orientation_error + out.orientation_error,
        max_tension_deviation=jnp.maximum(
            acc.max_tension_deviation, jnp.max(out.tension_deviation, axis=-1)
        ),
        sum_tension_deviation=acc.sum_tension_deviation + jnp.sum(out.tension_deviation, -1),
        max_tension_deviation_pct=jnp.maximum(acc.max_tension_deviation_pct, jnp.max(pct0, -1)),
        sum_tension_deviation_pct=acc.sum_tension_deviation_pct + jnp.sum(pct0, -1),
        count_tension_deviation_pct=acc.count_tension_deviation_pct + jnp.sum(valid, -1),
        max_tension_deviation_cable=jnp.maximum(
            acc.max_tension_deviation_cable, out.tension_deviation
        ),
        slack_time=acc.slack_time + out.slack_time,
        changes=acc.changes + (out.event_direction != 0),
        not_converged=acc.not_converged + (~out.converged),
        flagged=acc.flagged + (out.flags != 0),
        lost=acc.lost + ~jnp.isfinite(out.position_error),
        loss_reason=jnp.where(acc.loss_reason > 0, acc.loss_reason, out.loss_reason),
        loss_distance=jnp.where(acc.loss_reason > 0, acc.loss_distance, out.loss_distance),
    )


def finalize_metrics(acc: MetricAccumulator, duration: float) -> dict[str, np.ndarray]:
    """Per-sample metrics as NumPy arrays (leading sample axis), SI units."""
    a = {k: np.asarray(v) for k, v in acc._asdict().items()}
    n = a["steps"].astype(float)
    m = a["slack_time"].shape[-1]
    return {
        "max_position_error_m": a["max_position_error"],
        "mean_position_error_m": a["sum_position_error"] / n,
        "max_orientation_error_rad": a["max_orientation_error"],
        "mean_orientation_error_rad": a["sum_orientation_error"] / n,
        "max_tension_deviation_N": a["max_tension_deviation"],
        "mean_tension_deviation_N": a["sum_tension_deviation"] / (n * m),
        "max_tension_deviation_pct": a["max_tension_deviation_pct"],
        "mean_tension_deviation_pct": a["sum_tension_deviation_pct"]
        / np.maximum(a["count_tension_deviation_pct"], 1),
        "max_tension_deviation_per_cable_N": a["max_tension_deviation_cable"],
        "slack_fraction": a["slack_time"] / duration,
        "configuration_changes": a["changes"].sum(-1),
        "configuration_changes_per_cable": a["changes"],
        "not_converged_steps": a["not_converged"],
        "flagged_steps": a["flagged"],
        "lost_steps": a["lost"],
        "lost": a["lost"] > 0,
        # the lost steps are the last ones: the sample was lost at the end of period n - lost
        "lost_at_s": np.where(a["lost"] > 0, duration * (n - a["lost"] + 1) / n, np.nan),
        "loss_reason": a["loss_reason"],
        "loss_distance_m": np.where(a["lost"] > 0, a["loss_distance"], np.nan),
    }
