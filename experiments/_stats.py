"""Small statistics helpers for reports: confidence intervals of means and proportions."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["mean_ci", "clopper_pearson", "describe"]


def mean_ci(x, level: float = 0.95) -> tuple[float, float, float]:
    """Mean and its normal-approximation confidence interval (mean, lo, hi)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan, math.nan
    m = float(x.mean())
    if x.size < 2:
        return m, math.nan, math.nan
    z = _normal_quantile(0.5 + level / 2)
    h = z * float(x.std(ddof=1)) / math.sqrt(x.size)
    return m, m - h, m + h


def _normal_quantile(p: float) -> float:
    import mpmath

    return float(mpmath.sqrt(2) * mpmath.erfinv(2 * p - 1))


def _beta_quantile(q: float, a: float, b: float) -> float:
    import mpmath

    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if mpmath.betainc(a, b, 0, mid, regularized=True) < q:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float, float]:
    """Proportion k / n and its exact (Clopper-Pearson) binomial interval (p, lo, hi)."""
    if n <= 0:
        return math.nan, math.nan, math.nan
    alpha = 1.0 - level
    lo = 0.0 if k == 0 else _beta_quantile(alpha / 2, k, n - k + 1)
    hi = 1.0 if k == n else _beta_quantile(1 - alpha / 2, k + 1, n - k)
    return k / n, lo, hi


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
