"""One run of the two-loop controller on a trajectory: a `lax.scan` over inner periods."""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cdpr_jax._types import SampleParams
from cdpr_jax.control.laws import inner_law
from cdpr_jax.control.schedule import (
    CommandSchedule,
    ControllerSettings,
    WorkspaceError,
    command_schedule,
)
from cdpr_jax.engine.metrics import Metric, check_metrics, finalize_all, init_all, update_all
from cdpr_jax.engine.step import init_batch, step
from cdpr_jax.physics.kinematics import Pose
from cdpr_jax.physics.robot import Robot, check_stiffness
from cdpr_jax.physics.statics import apply_increment
from cdpr_jax.physics.tension import optimal_tensions
from cdpr_jax.settings import FlagThresholds
from cdpr_jax.uncertainty.models import MeasurementErrorModel

__all__ = ["SimResult", "simulate", "sample_params"]


def sample_params(
    robot: Robot, settings, stiffness=None, key=None, gains=None, initial_offset=None
) -> SampleParams:
    """One sample's `SampleParams` (no sample axis): stiffness (m,) N/m (default the
    robot's), key of the measurement errors, gains (Kp 1/s, kp -) of the inner law
    (`cdpr_jax.control.laws.inner_law`; default its `default`), initial_offset (6,)."""
    law = inner_law(settings, gains)
    if stiffness is not None:
        check_stiffness("stiffness", stiffness, robot.n_cables, scalar=False)
    k = robot.stiffness if stiffness is None else jnp.asarray(stiffness, jnp.float64)
    key = jax.random.key(0) if key is None else key
    offset = jnp.zeros(6) if initial_offset is None else jnp.asarray(initial_offset, jnp.float64)
    if offset.shape != (6,) or not bool(jnp.all(jnp.isfinite(offset))):
        raise ValueError(
            f"initial_offset: need 6 finite values (dp m, dtheta rad), got {initial_offset}"
        )
    return SampleParams(stiffness=k, error_key=key, law=law, initial_offset=offset)


@dataclasses.dataclass(frozen=True)
class SimResult:
    """Result of `simulate`: metrics (dict, SI units, see `cdpr_jax.engine.metrics`), the time
    series (pandas DataFrame, one row per inner period end, t = dt2 .. duration), the
    configuration changes (DataFrame: cable (1-based), time_s, direction), and the raw per-period
    outputs."""

    metrics: dict[str, Any]
    timeseries: Any
    events: Any
    outputs: Any
    schedule: CommandSchedule


@functools.partial(
    jax.jit, static_argnames=("settings", "model", "thresholds", "perturbed", "metrics")
)
def _run(robot, schedule, params, settings, model, thresholds, perturbed, metrics):
    state0, admissible = init_batch(robot, schedule, params, model, settings, perturbed)
    n = params.stiffness.shape[0]

    def body(carry, l):
        state, acc = carry
        state, out = step(robot, schedule, settings, model, thresholds, params, state, l)
        return (state, update_all(metrics, acc, out)), out

    (state, acc), outs = jax.lax.scan(
        body, (state0, init_all(metrics, n, robot.n_cables)), jnp.arange(settings.timing.n_inner)
    )
    return state0, admissible, acc, outs


def simulate(
    robot: Robot,
    trajectory,
    settings: ControllerSettings | None = None,
    *,
    stiffness=None,
    stiffness_assumed=None,
    error_model: MeasurementErrorModel | None = None,
    key=None,
    gains: tuple[float, float] | None = None,
    thresholds: FlagThresholds | None = None,
    schedule: CommandSchedule | None = None,
    initial_offset=None,
    metrics: tuple[Metric, ...] | None = None,
) -> SimResult:
    """Simulate one run of the discrete-time two-loop controller (float64, exact actuator).

    Args:
        robot: the robot; its stiffness is the controller's assumed K unless
            `stiffness_assumed` is given.
        trajectory: an object with `position(t)`, `rotation(t)` (see `cdpr_jax.Circle`).
        settings: controller and simulation settings (`ControllerSettings`).
        stiffness: (m,) N/m real cable stiffness (default: the assumed one).
        stiffness_assumed: N/m, scalar or (m,): the stiffness the controller assumes in its
            commands (default: the robot's; ignored where `schedule` is given).
        error_model: rest-length measurement error (default: none).
        key: PRNG key of the measurement errors.
        gains: (Kp 1/s, kp -) inner-loop gains (default `cdpr_jax.default_gains`).
        schedule: a precomputed `command_schedule` (reused across runs).
        initial_offset: (6,) offset (dp m, dtheta rad) of the start pose from the trajectory's
            first pose (see `InitialPoseErrorModel`; default: the platform starts on it).
        metrics: the run metrics (`Metric` objects; default `METRICS`, see
            `cdpr_jax.engine.metrics`).

    Returns:
        A `SimResult`.
    """
    import pandas as pd

    settings = ControllerSettings() if settings is None else settings
    metrics = check_metrics(metrics)
    model = MeasurementErrorModel() if error_model is None else error_model
    thresholds = FlagThresholds() if thresholds is None else thresholds
    # the arguments are checked before the schedule's work
    params = sample_params(robot, settings, stiffness, key, gains, initial_offset)
    if stiffness_assumed is not None:
        check_stiffness("stiffness_assumed", stiffness_assumed, robot.n_cables)
    if schedule is None:
        schedule = command_schedule(robot, trajectory, settings, stiffness_assumed)
    if initial_offset is not None:
        start = apply_increment(
            Pose(schedule.desired_position[0], schedule.desired_rotation[0]),
            params.initial_offset,
        )
        if not bool(
            optimal_tensions(robot, start, settings.laws.tau_min, settings.laws.tau_max).feasible
        ):
            raise WorkspaceError(
                f"initial_offset: the start pose {np.round(np.asarray(initial_offset), 6)}"
                " (offset from the trajectory's first pose) is outside the static workspace"
                " (no admissible tensions there)"
            )
    params = jax.tree_util.tree_map(lambda x: x[None], params)
    _, _, acc, outs = _run(
        robot, schedule, params, settings, model, thresholds, initial_offset is not None, metrics
    )
    values = finalize_all(metrics, acc, settings.timing.duration)
    outs = jax.tree_util.tree_map(lambda x: np.asarray(x[:, 0]), outs)
    m = robot.n_cables
    t = (np.arange(settings.timing.n_inner) + 1) * settings.timing.dt2
    cols: dict[str, Any] = {"t_s": t}
    for i, ax in enumerate("xyz"):
        cols[f"{ax}_m"] = outs.position[:, i]
        cols[f"{ax}_desired_m"] = np.asarray(schedule.desired_position)[1:, i]
    cols["position_error_m"] = outs.position_error
    cols["orientation_error_rad"] = outs.orientation_error
    opt = np.asarray(schedule.optimal_tension)[1:]
    for c in range(m):
        cols[f"tension_{c + 1}_N"] = outs.tensions[:, c]
        cols[f"optimal_tension_{c + 1}_N"] = opt[:, c]
        cols[f"l0_{c + 1}_m"] = outs.l0[:, c]
        cols[f"taut_{c + 1}"] = outs.taut[:, c]
    cols["residual_N"] = outs.residual
    cols["converged"] = outs.converged
    cols["flags"] = outs.flags
    timeseries = pd.DataFrame(cols)
    steps, cables = np.nonzero(outs.event_direction)
    events = pd.DataFrame(
        {
            "cable": cables + 1,
            "time_s": outs.event_time[steps, cables],
            "direction": np.where(
                outs.event_direction[steps, cables] > 0, "slack->taut", "taut->slack"
            ),
            "step": steps,
        }
    ).sort_values("time_s", ignore_index=True)
    return SimResult(
        {k: v[0].tolist() for k, v in values.items()}, timeseries, events, outs, schedule
    )
