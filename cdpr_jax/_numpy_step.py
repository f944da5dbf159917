"""The two-loop inner step in NumPy, for the benchmark baselines only.

Two versions, both batched over a leading sample axis (S may be 1 for the per-sample loop):

- `inner_step`, the core: the proportional law with l0m held per high-level period, the
  closed-form actuator, and the FK by a fixed number of Newton iterations with the analytic
  stiffness matrix (the algorithm of the JAX kernel), and nothing else.
- `full_step` with `run_full`: the step the JAX engine times, written in NumPy: the same core
  plus the measurement errors, the secant predictor of the warm start, the convergence test
  and the extra iterations of the samples that missed it,
  the condition estimate, the branch guard, the event estimate and slack time, the flags, the
  errors against the desired trajectory, the metric accumulators, and per chunk the quantile
  bands, the traces and the flagged-step buffer of the engine. Only the rare rescue path is
  simpler than the engine's (more Newton iterations for the samples that missed, no damped
  solver).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._montecarlo import band_quantiles
from ._step import CC_CHANGE, ILL_CONDITIONED, NEAR_SLACK, NOT_CONVERGED

# more plain iterations for the samples that still missed (the baseline's simple rescue)
RESCUE_ITERATIONS = 4


def robot_arrays(robot):
    """(exit points (m, 3), platform points (m, 3), weight m g): the robot as the NumPy steps
    take it (centre of mass at the platform's reference point)."""
    return (
        np.asarray(robot.exit_points),
        np.asarray(robot.platform_points),
        float(robot.mass * robot.gravity),
    )


def _skew(v):
    z = np.zeros_like(v[..., 0])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], -1),
            np.stack([v[..., 2], z, -v[..., 0]], -1),
            np.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def _expm(w):
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    k = _skew(w)
    th_safe = np.where(th < 1e-12, 1.0, th)
    a = np.where(th < 1e-12, 1.0, np.sin(th_safe) / th_safe)
    b = np.where(th < 1e-12, 0.5, (1 - np.cos(th_safe)) / th_safe**2)
    return np.eye(3) + a * k + b * (k @ k)


def _wrench(a_pts, b_pts, mass_g, l0, k, p, rot):
    """Cable vectors, lengths, tensions and the residual wrench (S, 6) of a batch."""
    lever = np.einsum("sij,mj->smi", rot, b_pts)
    d = a_pts[None] - p[:, None, :] - lever
    rho = np.linalg.norm(d, axis=-1)
    taut = rho > l0
    tau = np.where(taut, k * (rho - l0), 0.0)
    beta = tau / rho
    f = beta[..., None] * d
    w = np.array([0.0, 0.0, -mass_g])
    res = np.concatenate([f.sum(1) + w, np.cross(lever, f).sum(1)], axis=1)
    return lever, d, rho, taut, tau, beta, f, res


def terms(a_pts, b_pts, mass_g, l0, k, p, rot):
    """Residual (S, 6) and stiffness matrix (S, 6, 6) for a batch (centre of mass at p)."""
    lever, d, rho, taut, tau, beta, f, res = _wrench(a_pts, b_pts, mass_g, l0, k, p, rot)
    alpha = np.where(taut, k * l0 / rho**3, 0.0)
    eye = np.eye(3)
    ad = alpha[..., None] * d
    h_pp = beta.sum(1)[:, None, None] * eye + np.einsum("smi,smj->sij", d, ad)
    rxd = np.cross(lever, d)
    h_pt = _skew(-np.einsum("sm,smi->si", beta, lever)) + np.einsum("smi,smj->sij", ad, rxd)
    h_tt = (
        -np.einsum("smi,smj->sij", lever, beta[..., None] * lever)
        + (beta * (lever**2).sum(-1)).sum(1)[:, None, None] * eye
        + np.einsum("smi,smj->sij", rxd, alpha[..., None] * rxd)
        - np.einsum("smi,smj->sij", lever, f)
        + (f * lever).sum((1, 2))[:, None, None] * eye
    )
    h = np.concatenate(
        [np.concatenate([h_pp, h_pt], 2), np.concatenate([np.swapaxes(h_pt, 1, 2), h_tt], 2)], 1
    )
    return res, 0.5 * (h + np.swapaxes(h, 1, 2)), tau


def inner_step(robot_np, state, l0c, k, gain, u, dt2, new_cmd, n_newton):
    """One inner period for a batch; state = (p, rot, l0, v, l0m); n_newton fixed Newton
    iterations (the JAX kernel's `newton_iterations`)."""
    a_pts, b_pts, mass_g = robot_np
    p, rot, l0, v, l0m = state
    l0m = np.where(new_cmd, l0, l0m)
    order = gain * (l0c - l0m)
    x = dt2 / u
    g = -np.expm1(-x)
    l0_new = l0 + u * (v * g + order * (x - g))
    v_new = v * np.exp(-x) + order * g
    for _ in range(n_newton):
        res, h, _ = terms(a_pts, b_pts, mass_g, l0_new, k, p, rot)
        dx = np.linalg.solve(h, res[..., None])[..., 0]
        p = p + dx[:, :3]
        rot = _expm(dx[:, 3:]) @ rot
    res, _, tau = terms(a_pts, b_pts, mass_g, l0_new, k, p, rot)
    return (p, rot, l0_new, v_new, l0m), tau


class FullState(NamedTuple):
    """State of a batch at the start of an inner period (the fields of the JAX `SimState` the
    case needs: P law, error in the feedback path, measured once per high-level period)."""

    position: np.ndarray  # (S, 3) m
    rotation: np.ndarray  # (S, 3, 3)
    l0: np.ndarray  # (S, m) m real rest length (the actuator state)
    velocity: np.ndarray  # (S, m) m/s
    l0m_held: np.ndarray  # (S, m) m measurement held over the high-level period
    taut: np.ndarray  # (S, m) bool
    increment: np.ndarray  # (S, 6) last solve's motion: the predictor
    error: np.ndarray  # (S, m) m error of the last measurement
    lengths: np.ndarray  # (S, m) m cable lengths at the pose (the event function's rho)


class FullSettings(NamedTuple):
    """The static settings of `full_step` (SI units; the JAX `ControllerSettings` and
    `FlagThresholds` of the same names)."""

    ratio: int
    dt2: float
    time_constant: float
    gain: float
    velocity_limit: float
    newton_iterations: int
    newton_extra_iterations: int
    newton_tol: float
    branch_radius: float
    near_slack_tension: float
    near_slack_gap: float
    condition: float


def _cholesky_condition(h):
    """Positive definiteness and the condition estimate (max diag L / min diag L)^2 of the
    Cholesky factor, as the JAX kernel's; per matrix where the batched factorisation fails."""
    try:
        diag = np.abs(np.diagonal(np.linalg.cholesky(h), axis1=1, axis2=2))
        return np.ones(h.shape[0], bool), (diag.max(1) / diag.min(1)) ** 2
    except np.linalg.LinAlgError:
        ok = np.zeros(h.shape[0], bool)
        cond = np.full(h.shape[0], np.inf)
        for s in range(h.shape[0]):
            try:
                diag = np.abs(np.diagonal(np.linalg.cholesky(h[s])))
            except np.linalg.LinAlgError:
                continue
            ok[s], cond[s] = True, (diag.max() / diag.min()) ** 2
        return ok, cond


def _newton(robot_np, l0, k, p, rot, n_iter, tol):
    """`n_iter` (>= 1) Newton iterations, then the end residual: pose, lengths, taut,
    tensions, |residual|, converged, condition estimate. Positive definiteness and the
    condition come from the last iteration's matrix. Unlike the JAX kernel, which skips the
    step where the matrix is not positive definite, every step is taken; a sample whose last
    matrix is not positive definite is marked not converged, as there."""
    ok = cond = None
    for it in range(n_iter):
        res, h, _ = terms(*robot_np, l0, k, p, rot)
        if it == n_iter - 1:
            ok, cond = _cholesky_condition(h)
        dx = np.linalg.solve(h, res[..., None])[..., 0]
        p = p + dx[:, :3]
        rot = _expm(dx[:, 3:]) @ rot
    _, _, rho, taut, tau, _, _, res = _wrench(*robot_np, l0, k, p, rot)
    rnorm = np.linalg.norm(res, axis=-1)
    conv = (rnorm <= tol) & ok & np.all(np.isfinite(p), axis=-1)
    return p, rot, rho, taut, tau, rnorm, conv, cond


def full_step(robot_np, schedule, cfg: FullSettings, state: FullState, k, l, fresh_error):
    """One inner period l of a batch: (new state, outputs). `schedule`: NumPy arrays l0c
    (K, m), desired_position (L + 1, 3), desired_rotation (L + 1, 3, 3), optimal_tension
    (L + 1, m); `fresh_error` (S, m) m: the measurement error drawn at this period (used only
    when a measurement is taken, l % ratio == 0)."""
    dt2, u = cfg.dt2, cfg.time_constant
    new_cmd = l % cfg.ratio == 0
    error = fresh_error if new_cmd else state.error
    l0m = state.l0 + error if new_cmd else state.l0m_held
    order = np.clip(
        cfg.gain * (schedule.l0c[l // cfg.ratio] - l0m), -cfg.velocity_limit, cfg.velocity_limit
    )
    x = dt2 / u
    g = -np.expm1(-x)
    l0_real = state.l0 + u * (state.velocity * g + order * (x - g))
    v_end = state.velocity * np.exp(-x) + order * g
    p0, r0 = state.position, state.rotation
    g_prev = state.lengths - state.l0  # rho carried from the end of the last period
    # warm start: the secant predictor
    p = p0 + state.increment[:, :3]
    rot = _expm(state.increment[:, 3:]) @ r0
    solved = _newton(robot_np, l0_real, k, p, rot, cfg.newton_iterations, cfg.newton_tol)
    p, rot, rho, taut, tau, rnorm, conv, cond = solved
    finite = np.all(np.isfinite(p0), axis=-1)

    def iterate_missed(n_iter):
        """n_iter more iterations for the samples that missed (results written in place);
        False if none missed."""
        (miss,) = np.nonzero(~conv & finite)
        if miss.size:
            redo = _newton(
                robot_np, l0_real[miss], k[miss], p[miss], rot[miss], n_iter, cfg.newton_tol
            )
            for full, part in zip(solved, redo, strict=True):
                full[miss] = part
        return bool(miss.size)

    for _ in range(cfg.newton_extra_iterations):  # one more iteration for those that missed
        if not iterate_missed(1):
            break
    iterate_missed(RESCUE_ITERATIONS)  # the rare rescue: more iterations for those that missed
    far = ~(np.linalg.norm(p - p0, axis=-1) <= cfg.branch_radius)  # another branch: lost
    p[far], rot[far], tau[far] = np.nan, np.nan, np.nan
    conv = conv & ~far
    rel = rot @ np.swapaxes(r0, 1, 2)
    dtheta = 0.5 * np.stack(
        [rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]],
        axis=-1,
    )
    increment = np.concatenate([p - p0, dtheta], axis=-1)
    increment[~np.all(np.isfinite(increment), axis=-1)] = 0.0
    # configuration changes: linear estimate of the event time, slack time in the period
    g_end = rho - l0_real
    changed = taut != state.taut
    s_ev = dt2 * g_prev / np.where(g_prev != g_end, g_prev - g_end, 1.0)
    s_ev = np.clip(s_ev, 0.0, dt2)
    event_dir = np.where(changed, np.where(taut, 1, -1), 0)
    slack_time = np.where(changed, np.where(taut, s_ev, dt2 - s_ev), np.where(taut, 0.0, dt2))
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
        np.where(taut, tau < cfg.near_slack_tension, l0_real - rho < cfg.near_slack_gap), axis=-1
    )
    flags = (
        np.where(changed.any(-1), CC_CHANGE, 0)
        | np.where(near, NEAR_SLACK, 0)
        | np.where(conv, 0, NOT_CONVERGED)
        | np.where(cond > cfg.condition, ILL_CONDITIONED, 0)
    )
    lengths = np.where(np.all(np.isfinite(p), axis=-1)[:, None], rho, np.nan)  # NaN when lost
    new_state = FullState(p, rot, l0_real, v_end, l0m, taut, increment, error, lengths)
    out = {
        "position": p,
        "rotation": rot,
        "tensions": tau,
        "taut": taut,
        "l0_start": state.l0,
        "order": order,
        "start": state,
        "converged": conv,
        "event_direction": event_dir,
        "slack_time": slack_time,
        "position_error": pos_err,
        "orientation_error": ori_err,
        "tension_deviation": dev,
        "tension_deviation_pct": pct,
        "flags": flags,
    }
    return new_state, out


def _init_accumulators(n, m):
    z, zi = np.zeros(n), np.zeros(n, np.int64)
    acc = {
        key: z.copy()
        for key in (
            "max_pos",
            "sum_pos",
            "max_ori",
            "sum_ori",
            "max_dev",
            "sum_dev",
            "max_pct",
            "sum_pct",
        )
    }
    acc.update({key: zi.copy() for key in ("count_pct", "not_converged", "flagged", "lost")})
    acc.update(max_dev_cable=np.zeros((n, m)), slack_time=np.zeros((n, m)))
    acc["changes"] = np.zeros((n, m), np.int64)
    return acc


def _update_accumulators(acc, out):
    """`cdpr_jax._metrics.update_metrics` in NumPy, in place."""
    pct, dev = out["tension_deviation_pct"], out["tension_deviation"]
    valid = ~np.isnan(pct)
    pct0 = np.where(np.isnan(dev), np.nan, np.where(valid, pct, 0.0))
    np.maximum(acc["max_pos"], out["position_error"], out=acc["max_pos"])
    acc["sum_pos"] += out["position_error"]
    np.maximum(acc["max_ori"], out["orientation_error"], out=acc["max_ori"])
    acc["sum_ori"] += out["orientation_error"]
    np.maximum(acc["max_dev"], dev.max(-1), out=acc["max_dev"])
    acc["sum_dev"] += dev.sum(-1)
    np.maximum(acc["max_pct"], pct0.max(-1), out=acc["max_pct"])
    acc["sum_pct"] += pct0.sum(-1)
    acc["count_pct"] += valid.sum(-1)
    np.maximum(acc["max_dev_cable"], dev, out=acc["max_dev_cable"])
    acc["slack_time"] += out["slack_time"]
    acc["changes"] += out["event_direction"] != 0
    acc["not_converged"] += ~out["converged"]
    acc["flagged"] += out["flags"] != 0
    acc["lost"] += ~np.isfinite(out["position_error"])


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
):
    """`n_steps` periods of `full_step` with the engine's per-chunk reductions: metric
    accumulators, quantile bands (5/50/95/99 % and mean of the position error and each
    tension, every `band_stride`-th period), the traces of `trace_samples` and up to
    `record_capacity` flagged-step records. `draw_error(j)`: (S, m) m error of measurement j.
    Returns (state, accumulators, bands, traces, records, flagged count)."""
    n, m = state.l0.shape
    acc = _init_accumulators(n, m)
    bands, traces, records, n_flagged = [], [], [], 0
    traced = np.asarray(trace_samples)
    for c0 in range(0, n_steps, chunk_steps):
        steps = min(chunk_steps, n_steps - c0)
        signals = np.empty((steps // band_stride, n, 1 + m))
        trace = np.empty((steps, traced.size, 1 + m))
        for i in range(steps):
            l = c0 + i
            fresh = draw_error(l // cfg.ratio) if l % cfg.ratio == 0 else None
            state, out = full_step(robot_np, schedule, cfg, state, k, l, fresh)
            _update_accumulators(acc, out)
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
            bands.append((band_quantiles(signals)[0], signals.mean(axis=1)))
        traces.append(trace)
    return state, acc, bands, traces, records, n_flagged
