"""Differentiable figures of a study: the per-sample figures of a batch of samples as a
function of a few continuous settings (decision variables, or the uncertain inputs of a
sensitivity analysis), their smoothed forms, their forward-mode Jacobian, and the risk
measures over the samples that `tune` minimises.

Why forward mode. The two-loop step contains `lax.while_loop`s (the extra Newton iterations,
the rescue, the damped FK, the tension QP) and batch-level `lax.cond`s. Reverse mode does not
go through a `while_loop`; forward mode does, and with a handful of variables it costs one
tangent per variable, carried through the `lax.scan` over the periods with the state (memory
independent of the number of periods: no tape). `jax.jacfwd` carries the tangents together
(a `vmap` over the basis), so the primal run is computed once. The Jacobian obtained is the
exact derivative of the computed figures, Newton iterations included, on the pieces where the
computation is smooth: the tests compare it with central finite differences of the same
figures.

Figures (the engine's definitions, `cdpr_jax.engine.metrics`, over the end states of all inner
periods): `max_/mean_position_error_m`, `max_/mean_orientation_error_rad`,
`max_/mean_tension_deviation_N`, `max_/mean_tension_deviation_pct` (cables with optimal
tension 0 left out). A maximum is not differentiable where the period or cable attaining it
changes; its smoothed form is the log-sum-exp over every period (and cable) at a temperature
T in the figure's unit, T log sum exp(x / T): it lies between the maximum and the maximum
plus T log(number of terms), and its gradient weighs the near-maximal terms. Means need no
smoothing. Only the gradient sees the smoothed figures; the exact ones are what is reported.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cdpr_jax._types import SampleParams
from cdpr_jax.control.laws import GAIN_OPTIONS
from cdpr_jax.control.schedule import CommandSchedule, command_schedule, tensions_along
from cdpr_jax.engine._programs import programs_for
from cdpr_jax.engine.montecarlo import _params_for, sample_keys
from cdpr_jax.engine.step import init_batch, step
from cdpr_jax.physics.kinematics import Pose, gravity_wrench, wrench_matrix
from cdpr_jax.physics.linalg import spd_solve
from cdpr_jax.physics.tension import rest_length_command
from cdpr_jax.uncertainty.models import MeasurementErrorModel

__all__ = [
    "FIGURES",
    "DEFAULT_TEMPERATURE",
    "RISK_MEASURES",
    "Objective",
    "Constraint",
    "risk",
    "draw_samples",
    "Evaluator",
    "VARIABLE_UNITS",
    "unit_of",
]

# figure -> (reduction over the periods, signal)
FIGURES = {
    "max_position_error_m": ("max", "position"),
    "mean_position_error_m": ("mean", "position"),
    "max_orientation_error_rad": ("max", "orientation"),
    "mean_orientation_error_rad": ("mean", "orientation"),
    "max_tension_deviation_N": ("max", "deviation"),
    "mean_tension_deviation_N": ("mean", "deviation"),
    "max_tension_deviation_pct": ("max", "deviation_pct"),
    "mean_tension_deviation_pct": ("mean", "deviation_pct"),
}
FIGURE_NAMES = tuple(FIGURES)
# Default log-sum-exp temperature of each maximum, in its unit (m, rad, N, %): small against
# the figures of the paper's case 2 (maxima of a few mm, a few N, a few hundred %).
DEFAULT_TEMPERATURE = {
    "max_position_error_m": 1e-5,
    "max_orientation_error_rad": 1e-5,
    "max_tension_deviation_N": 0.01,
    "max_tension_deviation_pct": 1.0,
}
RISK_MEASURES = ("mean", "quantile", "cvar")
SIGNALS = ("position", "orientation", "deviation", "deviation_pct")


def _check_figure(name: str) -> None:
    if name not in FIGURES:
        raise ValueError(f"figure: unknown figure {name!r}; expected one of {FIGURE_NAMES}")


@dataclasses.dataclass(frozen=True)
class Objective:
    """A risk measure of one figure over the Monte-Carlo samples.

    figure: one of `FIGURES`. measure: "mean", "quantile" (the `level` quantile, linear
    interpolation as `np.quantile`) or "cvar" (the mean of the worst 1 - `level` fraction of
    the samples: conditional value at risk). temperature: of the smoothed maximum, in the
    figure's unit (default `DEFAULT_TEMPERATURE`; unused for a mean figure).
    """

    figure: str
    measure: str = "mean"
    level: float = 0.95
    temperature: float | None = None

    def __post_init__(self) -> None:
        _check_figure(self.figure)
        if self.measure not in RISK_MEASURES:
            raise ValueError(
                f"measure: unknown risk measure {self.measure!r}; expected one of {RISK_MEASURES}"
            )
        if not 0.0 < float(self.level) < 1.0:
            raise ValueError(f"level: must be in (0, 1), got {self.level}")
        if self.temperature is not None and not float(self.temperature) > 0:
            raise ValueError(f"temperature: must be > 0, got {self.temperature}")

    @property
    def smoothing(self) -> float | None:
        """The temperature used (None: a mean figure, not smoothed)."""
        if FIGURES[self.figure][0] == "mean":
            return None
        return float(self.temperature or DEFAULT_TEMPERATURE[self.figure])

    def label(self) -> str:
        if self.measure == "mean":
            return f"mean of {self.figure}"
        what = "quantile" if self.measure == "quantile" else "CVaR"
        return f"{what} {self.level:g} of {self.figure}"


@dataclasses.dataclass(frozen=True)
class Constraint:
    """A risk measure (see `Objective`) kept under `limit` by the penalty
    weight (max(0, value / limit - 1))^2 added to the objective (in its unit)."""

    figure: str
    limit: float
    measure: str = "quantile"
    level: float = 0.95
    weight: float = 100.0
    temperature: float | None = None

    def __post_init__(self) -> None:
        Objective(self.figure, self.measure, self.level, self.temperature)
        if not (float(self.limit) > 0 and math.isfinite(self.limit)):
            raise ValueError(f"limit: must be finite and > 0, got {self.limit}")
        if not float(self.weight) >= 0:
            raise ValueError(f"weight: must be >= 0, got {self.weight}")

    @property
    def risk(self) -> Objective:
        return Objective(self.figure, self.measure, self.level, self.temperature)

    def penalty(self, value):
        return self.weight * jnp.maximum(value / self.limit - 1.0, 0.0) ** 2


def risk(values, measure: str, level: float = 0.95):
    """A risk measure of `values` (S,) over the samples: the mean, the `level` quantile
    (linear interpolation, as `np.quantile`) or the CVaR at `level` (the mean of the upper
    1 - level tail of the empirical distribution: order statistic k of S weighs the length of
    [k / S, (k + 1) / S] inside [level, 1], over 1 - level). Piecewise linear in the values,
    so differentiable wherever their order does not change. NaN in, NaN out."""
    values = jnp.asarray(values)
    if measure == "mean":
        return jnp.mean(values)
    if measure == "quantile":
        return jnp.quantile(values, level)
    if measure != "cvar":
        raise ValueError(f"measure: unknown risk measure {measure!r}")
    n = values.shape[0]
    ordered = jnp.sort(values)
    k = np.arange(n)
    weights = np.clip(np.minimum((k + 1) / n, 1.0) - np.maximum(k / n, level), 0.0, None)
    weights = weights / (1.0 - level)
    return jnp.where(jnp.any(jnp.isnan(values)), jnp.nan, jnp.sum(weights * ordered))


# ------------------------------------------------------------------ samples


def draw_samples(study, n_samples: int, key) -> SampleParams:
    """The `SampleParams` of `n_samples` samples of a `Study`, drawn as `run_montecarlo`
    draws them: sample i from `fold_in(key, i)`, its real stiffness (around the study's
    `real_stiffness_nominal`) from fold_in 0, its measurement-error key
    fold_in 1, its start-pose offset fold_in 2; the study's inner law with its gains."""
    return _params_for(study, sample_keys(key, n_samples), study.settings)


# ------------------------------------------------------------------ the settings


# Variables of the evaluation: name -> what it sets. "stiffness_offset_i" (N/m, 1-based cable
# i) is added to the real stiffness of cable i of every sample; "error_*" set a parameter of
# the measurement-error distribution (in its unit).
CONTROL_VARIABLES = (
    *GAIN_OPTIONS,
    "tau_min",
    "stiffness_assumed",
    "velocity_limit",
)
ERROR_VARIABLES = ("error_low", "error_high", "error_mean", "error_std")
# The unit of a figure (its name's last part) and of each variable, for labels. The error
# variables are in the measurement-error model's own unit (its `unit`), not listed here.
_UNITS = {"m": "m", "rad": "rad", "N": "N", "pct": "%"}
VARIABLE_UNITS = {
    "proportional_gain": "1/s",
    "velocity_gain": "1",
    "tau_min": "N",
    "stiffness_assumed": "N/m",
    "velocity_limit": "m/s",
}


def unit_of(name: str) -> str | None:
    """The unit of a figure (`FIGURES`: "max_tension_deviation_pct" -> "%") or a variable
    ("stiffness_assumed" -> "N/m", "stiffness_offset_3" -> "N/m"); None where it has no unit
    of its own here (an error variable, an unknown name)."""
    if name in FIGURES:
        return _UNITS[name.rsplit("_", 1)[1]]
    if name.startswith("stiffness_offset_"):
        return "N/m"
    return VARIABLE_UNITS.get(name)


def check_variable(name: str, m: int) -> None:
    """Raise ValueError unless `name` is a variable of an evaluation of an m-cable robot."""
    if name in CONTROL_VARIABLES or name in ERROR_VARIABLES:
        return
    if name.startswith("stiffness_offset_"):
        idx = name.removeprefix("stiffness_offset_")
        if idx.isdigit() and 1 <= int(idx) <= m:
            return
    raise ValueError(
        f"variable: unknown variable {name!r}; expected one of {CONTROL_VARIABLES}, "
        f"{ERROR_VARIABLES} or stiffness_offset_1 .. stiffness_offset_{m}"
    )


def _traced_copy(obj, **fields):
    """A copy of a frozen settings object (a `MeasurementErrorModel`) whose `fields` hold
    traced values. Their `__post_init__` checks need concrete floats, so the copy is made
    without it; it lives inside one trace only (never hashed as a static argument), and the
    values it holds were checked where they were chosen (bounds)."""
    new = copy.copy(obj)
    for k, v in fields.items():
        object.__setattr__(new, k, v)
    return new


class _Targets(NamedTuple):
    """Desired poses of the high-level commands (at (k + look_ahead) dt1): sample- and
    setting-independent, for the schedule of a traced tension level or assumed stiffness."""

    position: jnp.ndarray  # (K, 3) m
    rotation: jnp.ndarray  # (K, 3, 3)


def _active_tensions(robot, pose: Pose, at_lo, at_hi, lo, hi):
    """The minimum-norm tensions at `pose` for a known active set (cables at lo / at hi):
    the free ones are the minimum-norm solution of W_F tau_F = b - W tau_A, by the normal
    equations W_F W_F^T y = r, tau_F = W_F^T y (Cholesky, no LAPACK call). The same tensions
    as `optimal_tensions` (whose polish is this solution by SVD) when the active set is its
    own, and differentiable in lo and hi."""
    w = wrench_matrix(robot, pose)
    b = -gravity_wrench(robot, pose)
    fixed = jnp.where(at_lo, lo, jnp.where(at_hi, hi, 0.0))
    w_free = w * (~(at_lo | at_hi))[None, :]
    y = spd_solve(w_free @ w_free.T, b - w @ fixed)[0]
    return fixed + w_free.T @ y


def active_sets(robot, base: CommandSchedule, targets: _Targets, tau_min, tau_max):
    """Which cables are at tau_min / tau_max in the optimal tensions at the schedule's inner
    instants and at the command targets, for the given (concrete) tension level: computed
    outside the differentiated program, by `optimal_tensions` (its LAPACK SVD, called inside
    a forward-mode program of the step, deadlocked the CPU thread pool: two batched SVD
    kernels waited for each other's workers)."""
    out = []
    for pos, rot in ((base.desired_position, base.desired_rotation), targets):
        sol = tensions_along(robot, pos, rot, tau_min, tau_max)
        tau = np.asarray(sol.tensions)
        out.append((tau <= float(tau_min), tau >= float(tau_max)))
    return tuple(jnp.asarray(v) for pair in out for v in pair)


def _schedule_with(robot, base: CommandSchedule, targets: _Targets, active, settings, values):
    """`base` (the study's `command_schedule`) with the tension level tau_min, the
    controller's assumed stiffness (a scalar, every cable) and/or the actuators' velocity
    limit (a scalar, every cable) of `values` traced: the same formulas as
    `command_schedule` (optimal tensions at the inner instants and at the command targets,
    for the active sets `active` of `active_sets`; rest-length commands rho - tau /
    K_assumed)."""
    if "velocity_limit" in values:
        base = base._replace(
            velocity_limit=jnp.broadcast_to(values["velocity_limit"], base.velocity_limit.shape)
        )
    if "tau_min" not in values and "stiffness_assumed" not in values:
        return base
    m = robot.n_cables
    k_assumed = base.stiffness_assumed
    if "stiffness_assumed" in values:
        k_assumed = jnp.broadcast_to(values["stiffness_assumed"], (m,))
    if "tau_min" in values:
        lo, hi = values["tau_min"], jnp.asarray(float(settings.laws.tau_max))
        lo_i, hi_i, lo_t, hi_t = active

        def tensions(p, r, a_lo, a_hi):
            return _active_tensions(robot, Pose(p, r), a_lo, a_hi, lo, hi)

        tau_i = jax.vmap(tensions)(base.desired_position, base.desired_rotation, lo_i, hi_i)
        tau_t = jax.vmap(tensions)(targets.position, targets.rotation, lo_t, hi_t)
    else:
        tau_i = base.optimal_tension
        rho_t = jax.vmap(lambda p, r: rest_length_command(robot, Pose(p, r), 0.0, 1.0))(
            targets.position, targets.rotation
        )
        tau_t = (rho_t - base.l0c) * base.stiffness_assumed[None, :]
    l0c = jax.vmap(lambda p, r, t: rest_length_command(robot, Pose(p, r), t, k_assumed))(
        targets.position, targets.rotation, tau_t
    )
    start = Pose(base.desired_position[0], base.desired_rotation[0])
    initial_l0 = rest_length_command(robot, start, tau_i[0], k_assumed)
    return base._replace(
        l0c=l0c, optimal_tension=tau_i, initial_l0=initial_l0, stiffness_assumed=k_assumed
    )


def _params_with(params: SampleParams, values) -> SampleParams:
    n, m = params.stiffness.shape
    gains = {name: jnp.broadcast_to(values[name], (n,)) for name in GAIN_OPTIONS if name in values}
    params = params._replace(law=params.law.with_options(gains))
    names = [f"stiffness_offset_{i + 1}" for i in range(m)]
    if any(name in values for name in names):
        offsets = jnp.stack([jnp.asarray(values.get(name, 0.0), jnp.float64) for name in names])
        params = params._replace(stiffness=params.stiffness + offsets[None, :])
    return params


def _model_with(model: MeasurementErrorModel, values) -> MeasurementErrorModel:
    fields = {n.removeprefix("error_"): values[n] for n in ERROR_VARIABLES if n in values}
    return _traced_copy(model, **fields) if fields else model


# ------------------------------------------------------------------ figures over a run


class _Acc(NamedTuple):
    """Per signal (position, orientation, deviation, deviation_pct), per sample: the exact
    running maximum, the log-sum-exp shift and sum, the running sum and count of terms; and
    per sample the configuration changes and the lost periods."""

    peak: jnp.ndarray  # (4, S)
    shift: jnp.ndarray  # (4, S)
    expsum: jnp.ndarray  # (4, S)
    total: jnp.ndarray  # (4, S)
    count: jnp.ndarray  # (4, S)
    changes: jnp.ndarray  # (S,)
    lost: jnp.ndarray  # (S,)


def _signals(out):
    """The four signals of one period: values (S, terms) and which terms count."""
    dev = out.tension_deviation
    pct = out.tension_deviation_pct
    # cables with optimal tension 0 are left out of the percentages (NaN there); a lost
    # sample keeps its NaN
    valid_pct = ~jnp.isnan(pct) | jnp.isnan(dev)
    pct = jnp.where(valid_pct, pct, 0.0)
    ones = jnp.ones_like(out.position_error[:, None], dtype=bool)
    return (
        (out.position_error[:, None], ones),
        (out.orientation_error[:, None], ones),
        (dev, jnp.ones_like(dev, dtype=bool)),
        (pct, valid_pct),
    )


def _init_acc(n: int) -> _Acc:
    z = jnp.zeros((4, n))
    return _Acc(z, z, z, z, z, jnp.zeros(n), jnp.zeros(n))


def _update_acc(acc: _Acc, out, temperatures) -> _Acc:
    rows = []
    for j, (x, valid) in enumerate(_signals(out)):
        t = temperatures[j]
        xm = jnp.where(valid, x, 0.0)  # figures are >= 0: 0 never raises a maximum
        peak = jnp.maximum(acc.peak[j], jnp.max(xm, axis=-1))
        # streaming log-sum-exp: sum exp((x - shift) / T) with a shift that is a running
        # maximum (a constant for the derivative: the result does not depend on it)
        shift = jax.lax.stop_gradient(jnp.maximum(acc.shift[j], jnp.max(xm, axis=-1)))
        terms = jnp.where(valid, jnp.exp((xm - shift[:, None]) / t), 0.0)
        expsum = acc.expsum[j] * jnp.exp((acc.shift[j] - shift) / t) + jnp.sum(terms, -1)
        total = acc.total[j] + jnp.sum(xm, axis=-1)
        count = acc.count[j] + jnp.sum(valid, axis=-1)
        rows.append((peak, shift, expsum, total, count))
    stacked = [jnp.stack(r) for r in zip(*rows, strict=True)]
    changes = acc.changes + jnp.sum(out.event_direction != 0, axis=-1)
    lost = acc.lost + ~jnp.isfinite(out.position_error)
    return _Acc(*stacked, changes, lost)


def _finish(acc: _Acc, temperatures, m: int):
    """(exact, smoothed) figures (S, len(FIGURES)) in the order of FIGURES, and the counts
    (S, 2): configuration changes, lost periods."""
    steps = acc.count[0]
    smooth_max = jnp.stack(
        [acc.shift[j] + temperatures[j] * jnp.log(acc.expsum[j]) for j in range(4)]
    )
    means = [
        acc.total[0] / steps,
        acc.total[1] / steps,
        acc.total[2] / (steps * m),
        acc.total[3] / jnp.maximum(acc.count[3], 1.0),
    ]
    index = {s: j for j, s in enumerate(SIGNALS)}
    exact, smooth = [], []
    for name in FIGURE_NAMES:
        kind, signal = FIGURES[name]
        j = index[signal]
        if kind == "max":
            exact.append(acc.peak[j])
            smooth.append(smooth_max[j])
        else:
            exact.append(means[j])
            smooth.append(means[j])
    counts = jnp.stack([acc.changes, acc.lost], axis=-1)
    return jnp.stack(exact, axis=-1), jnp.stack(smooth, axis=-1), counts


def _figures(
    x,
    robot,
    base,
    targets,
    active,
    params,
    *,
    names,
    settings,
    model,
    thresholds,
    perturbed,
    temperatures,
):
    """(exact, smoothed, counts) of the batch `params` for the variables `names` at the
    values x (len(names),); see `_finish`."""
    values = {n: x[i] for i, n in enumerate(names)}
    schedule = _schedule_with(robot, base, targets, active, settings, values)
    params = _params_with(params, values)
    model = _model_with(model, values)
    n = params.stiffness.shape[0]
    state, _ = init_batch(robot, schedule, params, model, settings, perturbed)

    def body(carry, l):
        st, acc = carry
        st, out = step(robot, schedule, settings, model, thresholds, params, st, l)
        return (st, _update_acc(acc, out, temperatures)), None

    (_, acc), _ = jax.lax.scan(body, (state, _init_acc(n)), jnp.arange(settings.timing.n_inner))
    return _finish(acc, temperatures, robot.n_cables)


def _figures_and_jacobian(x, *args, **static):
    """(exact, smoothed, counts, d smoothed / d x (S, 8, n)) by forward mode (see the module
    docstring)."""

    def f(x):
        exact, smooth, counts = _figures(x, *args, **static)
        return smooth, (exact, smooth, counts)

    jac, (exact, smooth, counts) = jax.jacfwd(f, has_aux=True)(x)
    return exact, smooth, counts, jac


@functools.lru_cache(maxsize=32)
def _program(jacobian: bool, compiler_options: tuple, **static):
    """The jitted evaluation of one device's samples (compiled once, loaded onto the other
    devices it runs on: `Evaluator._run`)."""
    fn = functools.partial(_figures_and_jacobian if jacobian else _figures, **static)
    return jax.jit(fn, compiler_options=dict(compiler_options) or None)


# ------------------------------------------------------------------ the evaluator


class Evaluator:
    """Per-sample figures of fixed samples (common random numbers) of a `Study` as a function
    of the variables `names` (see `check_variable`), and their forward-mode Jacobian.

    Args:
        study: the `Study` (robot, trajectory, settings, error model, thresholds, start-pose
            model; the controller's assumed stiffness unless a variable sets it).
        params: the samples (`draw_samples`), split over `devices` (default: all local
            devices). Each device runs its own copy of the program on its part of the
            samples, queued asynchronously as in the Monte-Carlo engine; the program is
            compiled once and loaded onto the other devices (`cdpr_jax.engine._programs`:
            the forward-mode program takes minutes to compile on a CPU). (One `shard_map`
            program over the host devices stalled on the CPU client in a tuning run: both
            device threads waited, never to return.)
        names: the variables.
        temperatures: per signal (position m, orientation rad, deviation N, deviation %),
            the log-sum-exp temperatures of the smoothed maxima (`temperatures_for`).
        compiler_options: XLA options of the compiled programs, e.g.
            {"xla_backend_optimization_level": 0}: the forward-mode program of the step
            compiles in minutes on a CPU, and this option makes it compile faster and run
            slower (worth it for tiny problems: tests; docs/performance.md, "Compilation").
    """

    def __init__(
        self,
        study,
        params: SampleParams,
        names,
        temperatures=None,
        devices=None,
        compiler_options=None,
    ):
        self.compiler_options = tuple(sorted((compiler_options or {}).items()))
        robot, s = study.robot, study.settings
        self.study, self.names = study, tuple(names)
        for name in self.names:
            check_variable(name, robot.n_cables)
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"names: repeated variable in {self.names}")
        self.base = command_schedule(robot, study.trajectory, s, study.stiffness_assumed)
        t_target = (np.arange(s.timing.n_outer) + s.laws.look_ahead) * s.timing.dt1
        self.targets = _Targets(
            jnp.asarray(study.trajectory.position(t_target)),
            jnp.asarray(study.trajectory.rotation(t_target)),
        )
        self.devices = tuple(jax.local_devices() if devices is None else devices)
        self.n_samples = int(params.stiffness.shape[0])
        self.set_samples(params)
        temps = temperatures_for(()) if temperatures is None else temperatures
        self._static = dict(
            names=self.names,
            settings=s,
            model=study.error_model,
            thresholds=study.thresholds,
            perturbed=study.initial_pose_error.active,
            temperatures=tuple(float(t) for t in temps),
        )

    def set_samples(self, params: SampleParams) -> None:
        """Evaluate other samples (the same number: the compiled program is reused)."""
        n = int(params.stiffness.shape[0])
        if n != self.n_samples:
            raise ValueError(f"params: {n} samples, the evaluator was made for {self.n_samples}")
        self.params = params
        n_dev = len(self.devices)
        per = math.ceil(n / n_dev)
        # equal parts (one program shape), the last padded with copies of sample 0
        idx = np.concatenate([np.arange(n), np.zeros(per * n_dev - n, int)])
        fixed = (self.study.robot, self.base, self.targets)
        self._parts = []
        for d, dev in enumerate(self.devices):
            part = jax.tree_util.tree_map(lambda x: x[idx[d * per : (d + 1) * per]], params)
            self._parts.append((dev, jax.device_put(fixed, dev), jax.device_put(part, dev)))

    def _active(self, x):
        if "tau_min" not in self.names:
            return ()
        s = self.study.settings
        tau_min = float(x[self.names.index("tau_min")])
        return active_sets(self.study.robot, self.base, self.targets, tau_min, s.laws.tau_max)

    def _run(self, x, jacobian: bool):
        fn = _program(jacobian, self.compiler_options, **self._static)
        x = np.asarray(x, np.float64).reshape(len(self.names))
        # every device's part is queued before any result is read
        active = self._active(x)
        args = [
            (jax.device_put(x, dev), *fixed, jax.device_put(active, dev), part)
            for dev, fixed, part in self._parts
        ]
        # one compile, loaded onto the other devices (cdpr_jax.engine._programs)
        programs, _ = programs_for(fn, args, [dev for dev, _, _ in self._parts])
        outs = [program(*a) for program, a in zip(programs, args, strict=True)]
        return tuple(
            np.concatenate([np.asarray(o[i]) for o in outs])[: self.n_samples]
            for i in range(len(outs[0]))
        )

    def lower(self, x, jacobian: bool = True):
        """The lowered program (a `jax.stages.Lowered`, not compiled) of the first device's
        part at the values x: to inspect what it calls (`.as_text()`)."""
        fn = _program(jacobian, self.compiler_options, **self._static)
        x = np.asarray(x, np.float64).reshape(len(self.names))
        dev, fixed, part = self._parts[0]
        return fn.lower(x, *fixed, self._active(x), part)

    def figures(self, x):
        """(exact, smoothed, counts) at the values x: figures (S, 8) in the order of
        `FIGURES`, counts (S, 2): configuration changes and lost periods per sample."""
        return self._run(x, False)

    def figures_and_jacobian(self, x):
        """(exact, smoothed, counts, d smoothed / d x (S, 8, n)) at the values x."""
        return self._run(x, True)


def temperatures_for(objectives) -> tuple[float, float, float, float]:
    """Per signal, the temperature of the smoothed maxima: that of the objective or
    constraint that uses the signal's maximum (the smallest if several), else the default."""
    temps = {s: None for s in SIGNALS}
    for o in objectives:
        t = o.smoothing
        if t is None:
            continue
        signal = FIGURES[o.figure][1]
        temps[signal] = t if temps[signal] is None else min(temps[signal], t)
    defaults = {FIGURES[f][1]: t for f, t in DEFAULT_TEMPERATURE.items()}
    return tuple(float(temps[s] or defaults[s]) for s in SIGNALS)
