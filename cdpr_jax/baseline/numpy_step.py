"""The two-loop inner step in NumPy, for the benchmark baselines only.

Two versions, both batched over a leading sample axis (S may be 1 for the per-sample loop):

- `inner_step`, the core: the proportional law with l0m held per high-level period, the
  closed-form actuator, and the FK by a fixed number of Newton iterations with the analytic
  stiffness matrix, and nothing else.
- `full_step` with `run_full`: the step the JAX engine (`step.step`) times, written in
  NumPy, for the readings the benchmark runs: the proportional or velocity law, the
  measurement taken every inner or every high-level period, the error in the feedback path or
  between encoder and cable (a fresh error there makes the real rest lengths jump at every
  measurement: the jump solve with its tangent predictor comes first, then the solve of the
  period), the closed-form actuator, the engine's FK solve path (`cdpr_jax.baseline.numpy_fk`:
  predictor, Newton iterations, acceptance, safeguarded extra iterations; a simpler rescue,
  counted), the condition estimate, the event estimate and slack time, the flags, the errors
  against the desired trajectory, the metric accumulators, and per chunk the quantile bands,
  the traces and the flagged-step buffer of the engine.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any, NamedTuple

import jax
import numpy as np

from cdpr_jax.baseline import numpy_fk as fk
from cdpr_jax.baseline.numpy_fk import RobotArrays, robot_arrays
from cdpr_jax.control.laws import LawInputs, inner_law
from cdpr_jax.engine.metrics import check_metrics, init_all, update_all
from cdpr_jax.engine.montecarlo import band_means, band_quantiles
from cdpr_jax.engine.step import real_length_jumps
from certify._record import Flag

__all__ = [
    "RobotArrays",
    "robot_arrays",
    "terms",
    "inner_step",
    "FullState",
    "FullSettings",
    "full_settings",
    "full_step",
    "FullRun",
    "run_full",
]


def terms(a_pts, b_pts, mass_g, l0, k, p, rot):
    """Residual (S, 6), symmetric stiffness matrix (S, 6, 6) and tensions (S, m) of a batch
    (centre of mass at p)."""
    return fk.terms(RobotArrays(a_pts, b_pts, mass_g), l0, k, p, rot)


def _expm(w):
    """exp([w]x) of a batch of rotation vectors (S, 3)."""
    return fk.rotate(w, np.broadcast_to(np.eye(3), w.shape[:-1] + (3, 3)))


def inner_step(robot_np, state, l0c, k, gain, u, dt2, new_cmd, n_newton):
    """One inner period for a batch; state = (p, rot, l0, v, l0m); n_newton fixed Newton
    iterations (np.linalg.solve on the stacked 6 x 6 systems)."""
    p, rot, l0, v, l0m = state
    l0m = np.where(new_cmd, l0, l0m)
    order = gain * (l0c - l0m)
    x = dt2 / u
    g = -np.expm1(-x)
    l0_new = l0 + u * (v * g + order * (x - g))
    v_new = v * np.exp(-x) + order * g
    for _ in range(n_newton):
        res, h, _ = terms(*robot_np, l0_new, k, p, rot)
        dx = np.linalg.solve(h, res[..., None])[..., 0]
        p = p + dx[:, :3]
        rot = _expm(dx[:, 3:]) @ rot
    res, _, tau = terms(*robot_np, l0_new, k, p, rot)
    return (p, rot, l0_new, v_new, l0m), tau


class FullState(NamedTuple):
    """State of a batch at the start of an inner period: the fields of the JAX `SimState`."""

    position: np.ndarray  # (S, 3) m
    rotation: np.ndarray  # (S, 3, 3)
    l0: np.ndarray  # (S, m) m actuator state (real l0, or the encoder reading)
    velocity: np.ndarray  # (S, m) m/s
    l0m_held: np.ndarray  # (S, m) m measurement held over the high-level period
    vm_held: np.ndarray  # (S, m) m/s
    taut: np.ndarray  # (S, m) bool
    increment: np.ndarray  # (S, 6) last solve's motion: the predictor
    error: np.ndarray  # (S, m) m error of the last measurement
    lengths: np.ndarray  # (S, m) m cable lengths at the pose (the event function's rho)
    factor: np.ndarray  # (S, 21) the last iteration's Cholesky factor (the next jump's predictor)


class FullSettings(NamedTuple):
    """The static settings of `full_step` (SI units): the JAX `ControllerSettings`,
    `MeasurementErrorModel.location`, the gains and `FlagThresholds` of the same names; see
    `full_settings`."""

    ratio: int
    dt1: float
    dt2: float
    time_constant: float
    law: str  # "proportional" or "velocity"
    measure_every: str  # "outer" or "inner"
    target: str  # "target_time" or "next_command"
    inner_law: Any  # the `InnerLaw` object of `law`, with float gains (its `order` on NumPy)
    velocity_limit: float
    substeps: int
    newton_iterations: int
    newton_extra_iterations: int
    newton_tol: float
    branch_radius: float
    jump_pieces: int
    location: str  # "feedback" or "encoder"
    jumps: bool  # the real rest lengths jump at every measurement
    near_slack_tension: float
    near_slack_gap: float
    condition: float


def full_settings(settings, model, gains, thresholds) -> FullSettings:
    """`FullSettings` from a `ControllerSettings`, a `MeasurementErrorModel`, the gains
    (Kp 1/s, kp; None: the defaults, see `cdpr_jax.control.laws.inner_law`) and
    `FlagThresholds`. ValueError for what the NumPy step does not do
    (the model-inversion law, event location by the secant)."""
    if settings.laws.law not in ("proportional", "velocity"):
        raise ValueError(
            f"law: the NumPy step runs 'proportional' or 'velocity', not {settings.laws.law!r}"
        )
    if settings.solver.locate_events:
        raise ValueError("locate_events: the NumPy step interpolates the events (set it False)")
    return FullSettings(
        settings.timing.ratio,
        settings.timing.dt1,
        settings.timing.dt2,
        settings.actuator.time_constant,
        settings.laws.law,
        settings.laws.measure_every,
        settings.laws.target,
        jax.tree_util.tree_map(float, inner_law(settings, gains)),
        settings.actuator.velocity_limit,
        settings.solver.substeps,
        settings.solver.newton_iterations,
        settings.solver.newton_extra_iterations,
        settings.solver.newton_tol,
        settings.solver.branch_radius,
        settings.solver.jump_pieces,
        model.location,
        real_length_jumps(model),
        thresholds.near_slack_tension,
        thresholds.near_slack_gap,
        thresholds.condition,
    )


def _phi(x):
    """x - 1 + exp(-x), as `actuator.x_plus_expm1_neg` (the series under 0.5)."""
    xs = np.minimum(x, 0.5)
    nested = np.ones_like(xs)
    for n in range(17, 2, -1):
        nested = 1.0 - xs / n * nested
    return np.where(x < 0.5, 0.5 * xs * xs * nested, x + np.expm1(-x))


def _actuator(l0, v, order, u, s):
    """Rest length and velocity of the closed-form actuator s after the period's start."""
    x = s / u
    return l0 + u * (v * (-np.expm1(-x)) + order * _phi(x)), v * np.exp(-x) - order * np.expm1(-x)


def _real(cfg, l0_state, error):
    return l0_state - error if cfg.location == "encoder" else l0_state


def measures(cfg: FullSettings, l) -> bool:
    """Whether a measurement is taken at period l (a new error is drawn)."""
    return cfg.measure_every == "inner" or l % cfg.ratio == 0


def measurement_index(cfg: FullSettings, l) -> int:
    """The index of the measurement taken at period l (its error's draw)."""
    return l if cfg.measure_every == "inner" else l // cfg.ratio


def _solve(robot_np, cfg, l0, k, p, rot, **kw):
    return fk.solve(
        robot_np,
        l0,
        k,
        p,
        rot,
        newton_iterations=cfg.newton_iterations,
        newton_extra_iterations=cfg.newton_extra_iterations,
        tol=cfg.newton_tol,
        radius=cfg.branch_radius,
        jump_pieces=cfg.jump_pieces,
        **kw,
    )


def _increment(p0, r0, p, rot):
    rel = rot @ np.swapaxes(r0, 1, 2)
    dtheta = 0.5 * np.stack(
        [rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]],
        axis=-1,
    )
    inc = np.concatenate([p - p0, dtheta], axis=-1)
    inc[~np.all(np.isfinite(inc), axis=-1)] = 0.0
    return inc


def full_step(robot_np, schedule, cfg: FullSettings, state: FullState, k, l, fresh_error):
    """One inner period l of a batch: (new state, outputs). `schedule`: the `CommandSchedule`
    as NumPy arrays; `fresh_error` (S, m) m: the error of the measurement taken at this period
    (used only when one is, see `measures`)."""
    with np.errstate(all="ignore"):  # lost samples carry NaN, as in the engine
        return _full_step(robot_np, schedule, cfg, state, k, l, fresh_error)


def _full_step(robot_np, schedule, cfg, state, k, l, fresh_error):
    dt2, u = cfg.dt2, cfg.time_constant
    kk = l // cfg.ratio
    new_cmd = l % cfg.ratio == 0
    t = l * dt2
    error = fresh_error if measures(cfg, l) else state.error
    l0m_now = state.l0 + error if cfg.location == "feedback" else state.l0
    if cfg.measure_every == "outer":
        l0m = l0m_now if new_cmd else state.l0m_held
        vm = state.velocity if new_cmd else state.vm_held
        t_meas = kk * cfg.dt1
    else:
        l0m, vm, t_meas = l0m_now, state.velocity, t
    l0c = schedule.l0c[kk]
    end = schedule.target_time[kk] if cfg.target == "target_time" else (kk + 1) * cfg.dt1
    order = cfg.inner_law.order(LawInputs(l0c, l0m, vm, u, t, t_meas, end))
    order = np.clip(order, -cfg.velocity_limit, cfg.velocity_limit)
    n, m = state.l0.shape
    p, rot = state.position, state.rotation
    l0_start = _real(cfg, state.l0, error)  # the actuator moves nothing at s = 0
    event_time = np.full((n, m), np.nan)
    event_dir = np.zeros((n, m), np.int64)
    slack_time = np.zeros((n, m))
    converged = np.ones(n, bool)
    loss_reason = np.zeros(n, np.int64)
    loss_distance = np.full(n, np.nan)
    rescued = np.zeros(n, bool)
    taut_prev = state.taut
    if cfg.jumps:
        # the real rest lengths jump at t: the equilibrium after the jump first
        l0_before = _real(cfg, state.l0, state.error)
        sol, reason, found, resc = _solve(
            robot_np, cfg, l0_start, k, p, rot, jump_from=(l0_before, state.taut, state.factor)
        )
        p, rot = sol.position, sol.rotation
        loss_reason = np.maximum(loss_reason, reason)
        loss_distance = np.where(reason > 0, found, loss_distance)
        rescued |= resc
        converged &= sol.converged
        jump = sol.taut != taut_prev
        event_time[jump] = t
        event_dir = np.where(jump, np.where(sol.taut, 1, -1), event_dir)
        taut_prev = sol.taut
        lengths = sol.lengths
    else:
        lengths = state.lengths
    start = state._replace(position=p, rotation=rot, taut=taut_prev, lengths=lengths)
    g_prev = lengths - l0_start
    increment = state.increment
    h = dt2 / cfg.substeps
    for sub in range(cfg.substeps):
        s_a, s_b = sub * h, (sub + 1) * h
        l0_real = _real(cfg, _actuator(state.l0, state.velocity, order, u, s_b)[0], error)
        p_a, r_a = p, rot
        carry = cfg.jumps and sub == cfg.substeps - 1
        sol, reason, found, resc, *carried = _solve(
            robot_np, cfg, l0_real, k, p, rot, increment=increment, with_factor=carry
        )
        factor = carried[0] if carried else state.factor
        p, rot = sol.position, sol.rotation
        loss_reason = np.maximum(loss_reason, reason)
        loss_distance = np.where(reason > 0, found, loss_distance)
        rescued |= resc
        increment = _increment(p_a, r_a, p, rot)
        converged &= sol.converged
        g = sol.lengths - l0_real
        changed = sol.taut != taut_prev
        s_ev = s_a + (s_b - s_a) * g_prev / np.where(g_prev != g, g_prev - g, 1.0)
        s_ev = np.clip(s_ev, s_a, s_b)
        first = changed & np.isnan(event_time)
        event_time = np.where(first, t + s_ev, event_time)
        event_dir = np.where(first, np.where(sol.taut, 1, -1), event_dir)
        slack_time += np.where(
            changed, np.where(sol.taut, s_ev - s_a, s_b - s_ev), np.where(sol.taut, 0.0, h)
        )
        taut_prev, g_prev = sol.taut, g
    tau = sol.tensions
    # against the desired trajectory
    pd, rd = schedule.desired_position[l + 1], schedule.desired_rotation[l + 1]
    tau_opt = schedule.optimal_tension[l + 1]
    pos_err = np.linalg.norm(p - pd, axis=-1)
    sin_half = np.linalg.norm(rot - rd, axis=(1, 2)) / (2.0 * np.sqrt(2.0))
    cos_half = np.sqrt(np.maximum((1.0 + np.sum(rd * rot, axis=(1, 2))) / 4.0, 0.0))
    ori_err = 2.0 * np.arctan2(sin_half, cos_half)
    dev = np.abs(tau - tau_opt)
    pct = np.where(tau_opt > 0, 100.0 * dev / np.where(tau_opt > 0, tau_opt, 1.0), np.nan)
    near = np.any(
        np.where(
            sol.taut, tau < cfg.near_slack_tension, l0_real - sol.lengths < cfg.near_slack_gap
        ),
        axis=-1,
    )
    flags = (
        np.where(np.any(~np.isnan(event_time), axis=-1), int(Flag.CC_CHANGE), 0)
        | np.where(near, int(Flag.NEAR_SLACK), 0)
        | np.where(converged, 0, int(Flag.NOT_CONVERGED))
        | np.where(sol.condition > cfg.condition, int(Flag.ILL_CONDITIONED), 0)
    )
    l0_end, v_end = _actuator(state.l0, state.velocity, order, u, dt2)
    finite = np.all(np.isfinite(p), axis=-1)
    new_state = FullState(
        p,
        rot,
        l0_end,
        v_end,
        l0m,
        vm,
        sol.taut,
        increment,
        error,
        np.where(finite[:, None], sol.lengths, np.nan),  # NaN when lost
        factor,
    )
    out = {
        "position": p,
        "rotation": rot,
        "tensions": tau,
        "taut": sol.taut,
        "l0_start": l0_start,
        "order": order,
        "start": start,
        "converged": converged,
        "condition": sol.condition,
        "event_time": event_time,
        "event_direction": event_dir,
        "slack_time": slack_time,
        "position_error": pos_err,
        "orientation_error": ori_err,
        "tension_deviation": dev,
        "tension_deviation_pct": pct,
        "flags": flags,
        "loss_reason": loss_reason,
        "loss_distance": loss_distance,
        "rescued": rescued,
    }
    return new_state, out


class FullRun(NamedTuple):
    """What `run_full` returns: the end state, the metric accumulators (`update_all`'s dict
    {metric name: its accumulator}, NumPy arrays with a leading sample axis; `finalize_all`
    gives the metrics), the bands ((quantiles, means) per chunk), the traces (per chunk),
    the flagged-step records, the count of flagged sample-periods and of the sample-solves
    sent to the (baseline's simpler) rescue."""

    state: FullState
    accumulators: dict
    bands: list
    traces: list
    records: list
    flagged: int
    rescued: int


def run_full(
    robot_np,
    schedule,
    cfg,
    state,
    k,
    n_steps,
    draw_error,
    chunk_steps=250,
    band_stride=10,
    trace_samples=(0,),
    record_capacity=1000,
    metrics=None,
) -> FullRun:
    """`n_steps` periods of `full_step` with the engine's per-chunk reductions: metric
    accumulators, quantile bands (5/50/95/99 % and mean of the position error and each
    tension over the alive samples, every `band_stride`-th period), the traces of
    `trace_samples` and up to `record_capacity` flagged-step records. `draw_error(j)`:
    (S, m) m error of measurement j (see `measures`, `measurement_index`). metrics: the
    engine's `Metric` objects (default `METRICS`), updated on NumPy arrays."""
    n, m = state.l0.shape
    metrics = check_metrics(metrics)
    acc = jax.tree_util.tree_map(np.asarray, init_all(metrics, n, m))
    bands, traces, records, n_flagged, n_rescued = [], [], [], 0, 0
    traced = np.asarray(trace_samples)
    for c0 in range(0, n_steps, chunk_steps):
        steps = min(chunk_steps, n_steps - c0)
        signals = np.empty((steps // band_stride, n, 1 + m))
        trace = np.empty((steps, traced.size, 1 + m))
        for i in range(steps):
            l = c0 + i
            fresh = draw_error(measurement_index(cfg, l)) if measures(cfg, l) else None
            state, out = full_step(robot_np, schedule, cfg, state, k, l, fresh)
            acc = update_all(metrics, acc, SimpleNamespace(**out))
            n_rescued += int(out["rescued"].sum())
            sig = np.concatenate([out["position_error"][:, None], out["tensions"]], axis=1)
            if (i + 1) % band_stride == 0:
                signals[i // band_stride] = sig
            trace[i] = sig[traced]
            (hit,) = np.nonzero(out["flags"])
            n_flagged += hit.size
            room = record_capacity - len(records)
            for s in hit[: max(room, 0)]:
                start = out["start"]
                records.append(
                    {
                        "sample": int(s),
                        "step": l,
                        "flags": int(out["flags"][s]),
                        "start": (start.position[s], start.rotation[s], start.taut[s]),
                        "l0_start": out["l0_start"][s],
                        "velocity": start.velocity[s],
                        "order": out["order"][s],
                        "end": (out["position"][s], out["rotation"][s], out["taut"][s]),
                    }
                )
        if len(signals):
            q, alive = band_quantiles(signals)
            bands.append((q, band_means(signals, alive)))
        traces.append(trace)
    return FullRun(state, acc, bands, traces, records, n_flagged, n_rescued)
