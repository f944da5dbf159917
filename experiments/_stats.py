"""Statistics helpers for reports; the intervals themselves are `cdpr_jax.engine.statistics`'s
(imported when called, so that `cdpr-mc validate` and `--help` do not import JAX)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["mean_ci", "proportion_ci", "describe"]


def mean_ci(x, level: float = 0.95) -> tuple[float, float, float]:
    """Mean and its normal-approximation confidence interval (mean, lo, hi)."""
    from cdpr_jax.engine.statistics import mean_ci as _mean_ci

    return _mean_ci(x, level)


def proportion_ci(k: int, n: int, level: float = 0.95) -> tuple[float, float, float]:
    """Proportion k / n and its exact binomial interval (p, lo, hi): the interval is
    `cdpr_jax.engine.statistics.clopper_pearson`'s (nan for n = 0)."""
    from cdpr_jax.engine.statistics import clopper_pearson

    lo, hi = clopper_pearson(k, n, level)
    return (k / n if n > 0 else math.nan), lo, hi


def describe(df, columns, level: float = 0.95):
    """Per column: n, mean, its CI, std, q05, q50, q95, q99, max (a DataFrame)."""
    import pandas as pd

    rows = []
    for col in columns:
        x = np.asarray(df[col], dtype=float)
        m, lo, hi = mean_ci(x, level)
        fin = x[np.isfinite(x)]
        q = np.quantile(fin, [0.05, 0.5, 0.95, 0.99]) if fin.size else [math.nan] * 4
        rows.append(
            {
                "metric": col,
                "n": int(fin.size),
                "mean": m,
                "ci_low": lo,
                "ci_high": hi,
                "std": float(fin.std(ddof=1)) if fin.size > 1 else math.nan,
                "q05": q[0],
                "q50": q[1],
                "q95": q[2],
                "q99": q[3],
                "max": float(fin.max()) if fin.size else math.nan,
            }
        )
    return pd.DataFrame(rows)
