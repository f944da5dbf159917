"""Which uncertain input matters: local gradients of the mean figures with respect to each
cable's real stiffness and to the bounds of the measurement error, and variance-based Sobol
indices of the uncertain inputs.

Gradients: `gradient_sensitivity` differentiates the figures of fixed samples (common random
numbers) by forward mode (`cdpr_jax.design.objective`) with respect to an offset (N/m) added to the
real stiffness of one cable in every sample, and to the parameters of the measurement-error
distribution (`low` and `high` of a uniform, `mean` and `std` of a normal, in its unit; with
the keys fixed, a drawn error moves with them: e = low + (high - low) U). The derivative of a
mean figure is the mean of the per-sample derivatives; its confidence interval is the normal
one of that mean.

Sobol: `sobol_indices` treats as inputs the real stiffness of each cable (when the stiffness
model is random: the model's distribution by its inverse CDF), the measurement-error
realisation (one input: the noise of a whole run, a uniform variable mapped to the PRNG key of
its errors) and the start-pose offset (one input likewise, when active). SALib draws the
Saltelli design (N (D + 2) runs, first-order and total indices), the engine's step runs them
as one batch, and SALib's estimators give the first-order and total indices with bootstrap
confidence intervals, per figure (the exact figures, not smoothed).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from cdpr_jax._types import SampleParams
from cdpr_jax.design.objective import FIGURE_NAMES, Evaluator, draw_samples, temperatures_for
from cdpr_jax.engine.montecarlo import as_key, real_stiffness_nominal
from cdpr_jax.uncertainty.models import initial_pose_offset

__all__ = ["gradient_sensitivity", "sobol_inputs", "sobol_indices", "sobol_analyze"]

# a uniform variable's share of the 2^31 PRNG seeds of one input's realisations
_SEEDS = 2**31 - 1


def _error_parameters(model) -> tuple[str, ...]:
    if model.distribution == "uniform":
        return ("low", "high")
    if model.distribution == "normal":
        return ("mean", "std")
    return ()


def gradient_sensitivity(
    study, n_samples: int, key, figures=None, *, temperatures=None, devices=None, level=0.95
):
    """Derivatives of the mean figures over `n_samples` samples of the study.

    Rows (a pandas DataFrame): input ("stiffness_i" per cable, "error_low" ...), figure,
    mean (of the figure; lost samples, whose figures are NaN, are left out of it and of the
    derivative), derivative (d mean / d input: per N/m of cable i's real stiffness,
    per unit of the error model for its bounds), ci_low, ci_high (normal `level` interval of
    the derivative over the samples), elasticity (relative change of the mean per relative
    change of the input: derivative x input value / mean, the input value being the mean
    real stiffness of the cable or the bound itself), per_pct (the change of the mean for a
    1 % change of the input: elasticity x mean / 100). Maxima are differentiated in their
    smoothed form (`temperatures`, default `DEFAULT_TEMPERATURE`).
    """
    import pandas as pd

    from cdpr_jax.engine.statistics import mean_ci

    figures = FIGURE_NAMES if figures is None else tuple(figures)
    m = study.robot.n_cables
    model = study.error_model
    err = _error_parameters(model)
    names = tuple(f"stiffness_offset_{i + 1}" for i in range(m)) + tuple(f"error_{p}" for p in err)
    x0 = np.concatenate([np.zeros(m), [getattr(model, p) for p in err]])
    params = draw_samples(study, n_samples, key)
    temps = temperatures_for(()) if temperatures is None else temperatures
    ev = Evaluator(study, params, names, temps, devices)
    _, smooth, _, jac = ev.figures_and_jacobian(x0)
    k_mean = np.asarray(params.stiffness).mean(axis=0)
    rows = []
    for j, name in enumerate(names):
        label = f"stiffness_{j + 1}" if j < m else name
        value = k_mean[j] if j < m else x0[j]
        for f in figures:
            c = FIGURE_NAMES.index(f)
            d, lo, hi = mean_ci(jac[:, c, j], level)
            finite = np.isfinite(smooth[:, c])
            mean = float(np.mean(smooth[finite, c])) if finite.any() else math.nan
            elasticity = d * value / mean if mean else math.nan
            rows.append(
                {
                    "input": label,
                    "figure": f,
                    "mean": mean,
                    "derivative": d,
                    "ci_low": lo,
                    "ci_high": hi,
                    "input_value": float(value),
                    "elasticity": elasticity,
                    "per_pct": elasticity * mean / 100.0,
                }
            )
    return pd.DataFrame(rows)


def sobol_inputs(study) -> list[str]:
    """The uncertain inputs of the study, in the order of `sobol_indices`' columns:
    stiffness_1 .. stiffness_m (a random stiffness model), measurement_error (an error
    distribution), initial_pose (an active start-pose model)."""
    names = []
    if study.stiffness_model.random:
        names += [f"stiffness_{i + 1}" for i in range(study.robot.n_cables)]
    if study.error_model.distribution != "none":
        names.append("measurement_error")
    if study.initial_pose_error.active:
        names.append("initial_pose")
    return names


def _params_from_unit(study, u, key) -> SampleParams:
    """SampleParams of the rows of u (S, D): the columns of `sobol_inputs`."""
    u = np.clip(np.asarray(u, np.float64), 1e-12, 1.0 - 1e-12)
    names = sobol_inputs(study)
    n = u.shape[0]
    base = draw_samples(study, 1, key)  # the study's gains and fixed draws
    col = {name: i for i, name in enumerate(names)}
    m = study.robot.n_cables
    if "stiffness_1" in col:
        nominal = real_stiffness_nominal(study)
        stiffness = study.stiffness_model.from_unit(
            jnp.asarray(u[:, :m]), jnp.asarray(nominal)[None, :]
        )
    else:
        stiffness = jnp.broadcast_to(base.stiffness, (n, m))
    seeds_e = jnp.zeros(n, jnp.uint32)
    if "measurement_error" in col:
        seeds_e = jnp.asarray(np.floor(u[:, col["measurement_error"]] * _SEEDS), jnp.uint32)
    k_err, k_pose = jax.random.split(jax.random.fold_in(key, 1))
    error_keys = jax.vmap(lambda s: jax.random.fold_in(k_err, s))(seeds_e)
    if "initial_pose" in col:
        seeds_p = jnp.asarray(np.floor(u[:, col["initial_pose"]] * _SEEDS), jnp.uint32)
        offsets = jax.vmap(
            lambda s: initial_pose_offset(study.initial_pose_error, jax.random.fold_in(k_pose, s))
        )(seeds_p)
    else:
        offsets = jnp.broadcast_to(base.initial_offset, (n, 6))
    law = jax.tree_util.tree_map(lambda g: jnp.broadcast_to(g, (n,)), base.law)
    return SampleParams(stiffness, error_keys, law, offsets)


def sobol_analyze(names, sample, evaluate, *, seed=0, num_resamples=200, level=0.95):
    """Saltelli design and SALib's Sobol estimators for a function of independent uniform
    inputs on [0, 1]: `evaluate(u (rows, D)) -> (rows, F)` outputs. Returns
    {output column: (S1, S1_conf, ST, ST_conf arrays of length D, dropped)}; `sample` is the
    base sample size N (a power of 2; N (D + 2) rows are evaluated); `dropped`: base rows
    left out because one of their runs gave a non-finite output (a lost sample)."""
    from SALib.analyze import sobol as sobol_analysis
    from SALib.sample import sobol as sobol_sample

    d = len(names)
    problem = {"num_vars": d, "names": list(names), "bounds": [[0.0, 1.0]] * d}
    u = sobol_sample.sample(problem, int(sample), calc_second_order=False, seed=seed)
    y = np.asarray(evaluate(u))
    out = {}
    for j in range(y.shape[1]):
        # the design is N blocks of D + 2 rows (A, the D mixed rows, B) of one base row: a
        # block with a non-finite output (a lost run) is left out whole, and counted
        blocks = y[:, j].reshape(-1, d + 2)
        keep = np.all(np.isfinite(blocks), axis=1)
        dropped = int(np.sum(~keep))
        if keep.sum() < 2:
            nan = np.full(d, np.nan)
            out[j] = (nan, nan, nan, nan, dropped)
            continue
        res = sobol_analysis.analyze(
            problem,
            blocks[keep].reshape(-1),
            calc_second_order=False,
            num_resamples=num_resamples,
            conf_level=level,
            seed=seed,
        )
        out[j] = (res["S1"], res["S1_conf"], res["ST"], res["ST_conf"], dropped)
    return out


def sobol_indices(
    study, n_base: int, key, figures=None, *, seed=0, devices=None, num_resamples=200, level=0.95
):
    """First-order and total Sobol indices of the study's uncertain inputs (`sobol_inputs`)
    for each figure, from n_base (D + 2) runs of the engine's step (n_base a power of 2).

    Rows (a pandas DataFrame): input, figure, S1, S1_conf, ST, ST_conf (half-widths of the
    bootstrap `level` intervals, SALib's), variance (of the figure over the design's runs),
    dropped_base_rows (base rows left out for a lost run: see `sobol_analyze`).
    Raises ValueError when the study has no uncertain input.
    """
    import pandas as pd

    key = as_key("key", key)
    names = sobol_inputs(study)
    if not names:
        raise ValueError("sobol_indices: the study has no uncertain input")
    if n_base < 2 or n_base & (n_base - 1):
        raise ValueError(f"n_base: must be a power of 2 (>= 2), got {n_base}")
    figures = FIGURE_NAMES if figures is None else tuple(figures)
    cols = [FIGURE_NAMES.index(f) for f in figures]
    cache = {}

    def evaluate(u):
        params = _params_from_unit(study, u, key)
        ev = Evaluator(study, params, (), temperatures_for(()), devices)
        exact, _, _ = ev.figures(np.zeros(0))
        cache["y"] = exact[:, cols]
        return cache["y"]

    res = sobol_analyze(
        names, n_base, evaluate, seed=seed, num_resamples=num_resamples, level=level
    )
    rows = []
    for j, f in enumerate(figures):
        s1, s1c, st, stc, dropped = res[j]
        y = cache["y"][:, j]
        var = float(np.var(y[np.isfinite(y)]))
        for i, name in enumerate(names):
            rows.append(
                {
                    "input": name,
                    "figure": f,
                    "S1": float(s1[i]),
                    "S1_conf": float(s1c[i]),
                    "ST": float(st[i]),
                    "ST_conf": float(stc[i]),
                    "variance": var,
                    "dropped_base_rows": dropped,
                }
            )
    return pd.DataFrame(rows)
