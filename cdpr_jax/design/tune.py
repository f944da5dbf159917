"""Robust design through the simulator: gradient-based tuning of a few continuous controller
settings against a risk measure of a figure over Monte-Carlo samples, with optax.

The samples are drawn once (`draw_samples`) and kept for every iteration (common random
numbers): the objective is then a deterministic function of the settings, and its gradient
that of the same function. Each iteration evaluates the per-sample figures and their
Jacobian with respect to the settings by forward mode through the whole simulation
(`cdpr_jax.design.objective`: the step's `while_loop`s rule reverse mode out), applies the risk
measure and the constraint penalties to the smoothed figures, and takes one optax step in
coordinates scaled to the bounds, followed by the projection on them. The exact figures of
the same samples are recorded beside the smoothed ones; the best iterate is the one with the
lowest exact penalised objective. A fresh held-out evaluation belongs to the caller
(`tuned_study` gives the `Study` to pass to `run_montecarlo`).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cdpr_jax.control.laws import GAIN_OPTIONS, LAWS, default_gains, inner_law
from cdpr_jax.control.schedule import WorkspaceError, command_schedule
from cdpr_jax.design.objective import (
    CONTROL_VARIABLES,
    FIGURE_NAMES,
    Evaluator,
    Objective,
    draw_samples,
    risk,
    temperatures_for,
)
from cdpr_jax.engine.montecarlo import real_stiffness_nominal

__all__ = [
    "Variable",
    "TuneResult",
    "OPTIMISERS",
    "tune",
    "optimise",
    "tuned_study",
    "study_values",
    "check_variables",
]

# optax optimisers that take the learning rate as their first argument
OPTIMISERS = (
    "adam",
    "adamw",
    "adamax",
    "adabelief",
    "adagrad",
    "amsgrad",
    "lamb",
    "lion",
    "nadam",
    "novograd",
    "radam",
    "rmsprop",
    "sgd",
    "yogi",
)
SCALES = ("linear", "log")


@dataclasses.dataclass(frozen=True)
class Variable:
    """A continuous decision variable with bounds (SI units).

    name: "proportional_gain" (1/s, the "proportional" law), "velocity_gain" (-, the
    "velocity" law), "tau_min" (N, the tension level of the tension distribution),
    "stiffness_assumed" (N/m, the controller's assumed stiffness of every cable) or
    "velocity_limit" (m/s, the bound on the actuator order). lower, upper: bounds.
    initial: the start (default: the study's value, projected on the bounds). scale: the
    optimiser works on (x - lower) / (upper - lower) ("linear") or on
    log(x / lower) / log(upper / lower) ("log", positive bounds): a learning rate is then a
    fraction of the range.
    """

    name: str
    lower: float
    upper: float
    initial: float | None = None
    scale: str = "linear"

    def __post_init__(self) -> None:
        if self.name not in CONTROL_VARIABLES:
            raise ValueError(
                f"name: unknown decision variable {self.name!r}; expected one of "
                f"{CONTROL_VARIABLES}"
            )
        lo, hi = float(self.lower), float(self.upper)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"{self.name}: need finite bounds lower < upper, got {lo}, {hi}")
        if self.scale not in SCALES:
            raise ValueError(f"{self.name}: scale must be one of {SCALES}, got {self.scale!r}")
        if self.scale == "log" and lo <= 0:
            raise ValueError(f"{self.name}: a log scale needs lower > 0, got {lo}")
        if self.name != "tau_min" and lo <= 0:
            raise ValueError(f"{self.name}: lower bound must be > 0, got {lo}")
        if self.name == "tau_min" and lo < 0:
            raise ValueError(f"tau_min: lower bound must be >= 0 N, got {lo}")
        if self.initial is not None and not lo <= float(self.initial) <= hi:
            raise ValueError(f"{self.name}: initial {self.initial} outside [{lo}, {hi}]")

    def to_unit(self, x: float) -> float:
        lo, hi = self.lower, self.upper
        if self.scale == "log":
            return math.log(x / lo) / math.log(hi / lo)
        return (x - lo) / (hi - lo)

    def from_unit(self, u: float) -> float:
        lo, hi = self.lower, self.upper
        if self.scale == "log":
            return lo * (hi / lo) ** u
        return lo + u * (hi - lo)

    def dx_du(self, u: float) -> float:
        if self.scale == "log":
            return self.from_unit(u) * math.log(self.upper / self.lower)
        return self.upper - self.lower


def study_values(study) -> dict[str, float]:
    """The study's value of every decision variable (NaN where it has none: a gain of the
    other law, an infinite velocity limit, a per-cable assumed stiffness)."""
    gains = inner_law(study.settings, study.gains).option_values()
    k = study.robot.stiffness if study.stiffness_assumed is None else study.stiffness_assumed
    k = np.broadcast_to(np.asarray(k, float), (study.robot.n_cables,))
    v = float(study.settings.actuator.velocity_limit)
    return {
        **{name: float(gains.get(name, math.nan)) for name in GAIN_OPTIONS},
        "tau_min": float(study.settings.laws.tau_min),
        "stiffness_assumed": float(k[0]) if np.all(k == k[0]) else math.nan,
        "velocity_limit": v if math.isfinite(v) else math.nan,
    }


def check_variables(study, variables) -> None:
    """Raise ValueError (naming the variable) for a variable the study cannot tune."""
    names = [v.name for v in variables]
    if not names:
        raise ValueError("variables: at least one decision variable is needed")
    if len(set(names)) != len(names):
        raise ValueError(f"variables: repeated variable in {names}")
    law = study.settings.laws.law
    values = study_values(study)
    for v in variables:
        if v.name in GAIN_OPTIONS and v.name not in LAWS[law].options:
            raise ValueError(f"{v.name}: the inner law is {law!r}, which has no {v.name}")
        if v.name == "stiffness_assumed":
            if math.isnan(values["stiffness_assumed"]):
                raise ValueError(
                    "stiffness_assumed: the study's assumed stiffness differs per cable"
                )
        if v.name == "tau_min" and not v.upper < study.settings.laws.tau_max:
            raise ValueError(f"tau_min: upper bound {v.upper} N must be below tau_max")
        if v.name == "tau_min" and study.initial_pose_error.active:
            raise ValueError(
                "tau_min: not a variable of a study with a start-pose error (the perturbed "
                "start's tensions are computed with the study's own tau_min)"
            )
        if v.initial is None and math.isnan(values[v.name]):
            raise ValueError(f"{v.name}: the study has no value of it; give `initial`")
    tau = [v for v in variables if v.name == "tau_min"]
    if tau:
        # feasibility shrinks as tau_min rises: the upper bound is the one to check
        settings = study.settings.replace(tau_min=float(tau[0].upper))
        try:
            command_schedule(study.robot, study.trajectory, settings, study.stiffness_assumed)
        except WorkspaceError as exc:
            raise ValueError(
                f"tau_min: upper bound {tau[0].upper} N is infeasible: {exc}"
            ) from None


def tuned_study(study, values: dict[str, float]):
    """The `Study` with the decision variables set to `values` (for `run_montecarlo`). A
    tuned assumed stiffness changes the controller only: the study's real-stiffness nominal
    (`real_stiffness_nominal`) is kept as `stiffness_nominal`, so that the same key draws the
    same real cables."""
    settings = study.settings
    kp, kv = default_gains(settings) if study.gains is None else study.gains
    kp = float(values.get("proportional_gain", kp))
    kv = float(values.get("velocity_gain", kv))
    repl = {k: float(values[k]) for k in ("tau_min", "velocity_limit") if k in values}
    k_assumed, k_real = study.stiffness_assumed, study.stiffness_nominal
    if "stiffness_assumed" in values:
        # the controller's K moves, the real cables' nominal stays where it was
        k_real = real_stiffness_nominal(study)
        k_assumed = np.full(study.robot.n_cables, float(values["stiffness_assumed"]))
    return dataclasses.replace(
        study,
        settings=settings.replace(**repl),
        gains=(kp, kv),
        stiffness_assumed=k_assumed,
        stiffness_nominal=k_real,
    )


@dataclasses.dataclass
class TuneResult:
    """Result of `tune`.

    history: a pandas DataFrame, one row per evaluated iterate: step, objective (smoothed,
    with penalties), objective_exact, risk and risk_exact (the objective's risk measure
    alone), one `constraint_i` / `constraint_i_exact` value per constraint, the variables,
    `grad_NAME` (d objective / d variable, physical units), mean configuration changes per
    sample, lost samples, seconds. initial, best: variable values; best_step: the row of the
    lowest objective_exact; stop_reason: why it stopped. timings: compile_s (the first
    iteration, compilation included), step_s (mean of the others). dropped_samples: training
    samples lost at the start (NaN figures: the FK found no equilibrium on the run's branch),
    left out of the objective; a sample lost at a later iterate stops the loop.
    """

    history: Any
    initial: dict[str, float]
    best: dict[str, float]
    best_step: int
    stop_reason: str
    timings: dict
    dropped_samples: int = 0


def _penalised(figures, objective: Objective, constraints):
    cols = {f: i for i, f in enumerate(FIGURE_NAMES)}
    main = risk(figures[:, cols[objective.figure]], objective.measure, objective.level)
    values = [risk(figures[:, cols[c.figure]], c.measure, c.level) for c in constraints]
    total = main + sum((c.penalty(v) for c, v in zip(constraints, values, strict=True)), 0.0)
    return total, (main, jnp.stack(values) if values else jnp.zeros(0))


def _progress(total: int, enabled: bool):
    if not enabled or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="step", desc="tune", file=sys.stderr)


def tune(
    study,
    variables,
    objective: Objective,
    constraints=(),
    *,
    n_samples: int = 64,
    key=None,
    optimiser: str = "adam",
    learning_rate: float = 0.05,
    steps: int = 40,
    patience: int = 8,
    tolerance: float = 1e-4,
    devices=None,
    progress: bool = True,
    compiler_options=None,
) -> TuneResult:
    """Minimise a risk measure of a figure over the study's samples by a gradient method.

    Args:
        study: the `Study` (its settings are the start and the fixed part).
        variables: `Variable`s (bounds). objective: an `Objective`. constraints:
            `Constraint`s, as penalties.
        n_samples: training samples, drawn once from `key` (default key 0) as
            `run_montecarlo` draws them and kept (common random numbers).
        optimiser: an optax optimiser name (`OPTIMISERS`), built as
            `optax.<name>(learning_rate)`; the learning rate is in the variables' unit
            coordinates (see `Variable.scale`).
        steps: most optimiser steps. patience, tolerance: stop when the exact objective has
            not improved by more than `tolerance` (relative) for `patience` steps.
        devices: devices the samples are split over (default: all local devices).
        progress: a progress bar on a terminal (stderr).
        compiler_options: XLA options of the evaluation program (see `Evaluator`).

    Returns:
        A `TuneResult`.

    Raises:
        ValueError: a variable the study cannot tune (see `check_variables`), an unknown
            optimiser, non-positive sizes.
    """

    variables = tuple(variables)
    constraints = tuple(constraints)
    check_variables(study, variables)
    if optimiser not in OPTIMISERS:
        raise ValueError(
            f"optimiser: unknown optimiser {optimiser!r}; expected one of {OPTIMISERS}"
        )
    if not learning_rate > 0:
        raise ValueError(f"learning_rate: must be > 0, got {learning_rate}")
    for name, v in (("n_samples", n_samples), ("steps", steps), ("patience", patience)):
        if int(v) < 1:
            raise ValueError(f"{name}: must be >= 1, got {v}")
    key = jax.random.key(0) if key is None else key
    names = tuple(v.name for v in variables)
    temperatures = temperatures_for((objective, *(c.risk for c in constraints)))
    params = draw_samples(study, n_samples, key)
    evaluator = Evaluator(study, params, names, temperatures, devices, compiler_options)
    start = study_values(study)
    x0 = {
        v.name: float(np.clip(start[v.name] if v.initial is None else v.initial, v.lower, v.upper))
        for v in variables
    }
    return optimise(
        evaluator.figures_and_jacobian,
        variables,
        x0,
        objective,
        constraints,
        optimiser=optimiser,
        learning_rate=learning_rate,
        steps=steps,
        patience=patience,
        tolerance=tolerance,
        progress=progress,
    )


def optimise(
    evaluate,
    variables,
    x0: dict[str, float],
    objective: Objective,
    constraints=(),
    *,
    optimiser: str = "adam",
    learning_rate: float = 0.05,
    steps: int = 40,
    patience: int = 8,
    tolerance: float = 1e-4,
    progress: bool = False,
) -> TuneResult:
    """The optimisation loop of `tune` for any `evaluate(x (n,)) -> (exact (S, 8),
    smoothed (S, 8), counts (S, 2), d smoothed / d x (S, 8, n))` (`Evaluator`'s
    `figures_and_jacobian`; figures in the order of `FIGURES`) from the values `x0`."""
    import optax
    import pandas as pd

    variables, constraints = tuple(variables), tuple(constraints)
    if optimiser not in OPTIMISERS:
        raise ValueError(
            f"optimiser: unknown optimiser {optimiser!r}; expected one of {OPTIMISERS}"
        )
    if not learning_rate > 0:
        raise ValueError(f"learning_rate: must be > 0, got {learning_rate}")
    for name, v in (("steps", steps), ("patience", patience)):
        if int(v) < 1:
            raise ValueError(f"{name}: must be >= 1, got {v}")
    u = jnp.asarray([v.to_unit(x0[v.name]) for v in variables])
    opt = getattr(optax, optimiser)(learning_rate)
    state = opt.init(u)
    value_and_grad = jax.jit(
        jax.value_and_grad(lambda f: _penalised(f, objective, constraints), has_aux=True)
    )
    exact_value = jax.jit(lambda f: _penalised(f, objective, constraints))
    rows, best, best_step, since = [], math.inf, 0, 0
    best_u = u
    stop = f"step limit ({steps} steps)"
    bar = _progress(steps + 1, progress)
    seconds = []
    for k in range(steps + 1):
        t0 = time.perf_counter()
        xs = [v.from_unit(float(u[i])) for i, v in enumerate(variables)]
        exact, smooth, counts, jac = evaluate(np.asarray(xs))
        if k == 0:
            # samples lost at the start (no equilibrium found along the run: NaN figures)
            # are left out of the training set, and counted; one lost later stops the loop
            keep = np.all(np.isfinite(exact), axis=1) & (counts[:, 1] == 0)
            if not keep.any():
                keep[:] = True  # all lost: the loop stops on the non-finite objective
            dropped = int(np.sum(~keep))
        exact, smooth, counts, jac = exact[keep], smooth[keep], counts[keep], jac[keep]
        (total, (main, cons)), g_fig = value_and_grad(jnp.asarray(smooth))
        total_e, (main_e, cons_e) = exact_value(jnp.asarray(exact))
        g_x = np.einsum("sf,sfn->n", np.asarray(g_fig), np.asarray(jac))
        seconds.append(time.perf_counter() - t0)
        row = {
            "step": k,
            "objective": float(total),
            "objective_exact": float(total_e),
            "risk": float(main),
            "risk_exact": float(main_e),
        }
        for i in range(len(constraints)):
            row[f"constraint_{i + 1}"] = float(cons[i])
            row[f"constraint_{i + 1}_exact"] = float(cons_e[i])
        for i, v in enumerate(variables):
            row[v.name] = xs[i]
            row[f"grad_{v.name}"] = float(g_x[i])
        row["configuration_changes"] = float(np.mean(counts[:, 0]))
        row["lost_samples"] = int(np.sum(counts[:, 1] > 0))
        row["seconds"] = seconds[-1]
        rows.append(row)
        if bar is not None:
            bar.set_postfix(objective=f"{float(total_e):.5g}")
            bar.update(1)
        if not (np.isfinite(float(total)) and np.all(np.isfinite(g_x))):
            stop = (
                f"non-finite objective or gradient at step {k} ({row['lost_samples']} lost samples)"
            )
            break
        value = float(total_e)
        if k == 0 or value < best - tolerance * abs(best):
            since = 0
        else:
            since += 1  # patience counts the steps without an improvement above tolerance
        if k == 0 or value < best:
            best, best_step, best_u = value, k, u
        if since >= patience:
            stop = f"no improvement by more than {tolerance:g} (relative) in {patience} steps"
            break
        if k == steps:
            break
        g_u = jnp.asarray([g_x[i] * v.dx_du(float(u[i])) for i, v in enumerate(variables)])
        updates, state = opt.update(g_u, state, u)
        u = optax.projections.projection_box(optax.apply_updates(u, updates), 0.0, 1.0)
    if bar is not None:
        bar.close()
    history = pd.DataFrame(rows)
    best_x = {v.name: v.from_unit(float(best_u[i])) for i, v in enumerate(variables)}
    return TuneResult(
        history=history,
        initial=dict(x0),
        best=best_x,
        best_step=best_step,
        stop_reason=stop,
        dropped_samples=dropped,
        timings={
            "compile_s": seconds[0],
            "step_s": float(np.mean(seconds[1:])) if len(seconds) > 1 else math.nan,
            "steps": len(rows),
        },
    )
