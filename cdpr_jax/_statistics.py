"""Statistics of per-sample metrics with confidence intervals (pandas in, pandas out)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["summarize", "clopper_pearson", "mean_ci"]

_QUANTILES = (0.05, 0.50, 0.95, 0.99)


def _normal_quantile(p: float) -> float:
    import mpmath

    return float(mpmath.sqrt(2) * mpmath.erfinv(2 * p - 1))


def mean_ci(values, confidence: float = 0.95) -> tuple[float, float, float]:
    """Mean and its normal-approximation confidence interval (mean +- z s / sqrt(n))."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    n = v.size
    if n == 0:
        return math.nan, math.nan, math.nan
    mean = float(v.mean())
    if n < 2:
        return mean, math.nan, math.nan
    half = _normal_quantile(0.5 + confidence / 2) * float(v.std(ddof=1)) / math.sqrt(n)
    return mean, mean - half, mean + half


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact binomial confidence interval for a proportion k / n."""
    import mpmath

    alpha = 1.0 - confidence
    if n <= 0:
        return math.nan, math.nan

    def beta_ppf(q, a, b):  # bisection on the (monotone) regularised incomplete beta
        lo_, hi_ = 0.0, 1.0
        for _ in range(60):
            mid = 0.5 * (lo_ + hi_)
            if mpmath.betainc(a, b, 0, mid, regularized=True) < q:
                lo_ = mid
            else:
                hi_ = mid
        return 0.5 * (lo_ + hi_)

    lo = 0.0 if k == 0 else beta_ppf(alpha / 2, k, n - k + 1)
    hi = 1.0 if k == n else beta_ppf(1 - alpha / 2, k + 1, n - k)
    return lo, hi


def summarize(per_sample, confidence: float = 0.95):
    """Summary table: one row per scalar metric (mean, std, quantiles, CI of the mean), and one
    row per cable for the probability that it goes slack at least once, and one for the
    probability that a sample is lost (exact binomial CIs). The figures of a metric are over
    the samples where it is finite (its n); the loss columns (lost, lost_at_s, loss_reason,
    loss_distance_m) are summarised by that last row only."""
    import pandas as pd

    rows = []
    skip = {"sample_id", "lost", "lost_at_s", "loss_reason", "loss_distance_m"}
    for col in per_sample.columns:
        if col in skip or col.startswith("stiffness_") or col.startswith("slack_fraction_"):
            continue
        v = per_sample[col].to_numpy(dtype=float)
        mean, lo, hi = mean_ci(v, confidence)
        q = np.nanquantile(v, _QUANTILES) if np.isfinite(v).any() else [math.nan] * 4
        rows.append(
            {
                "metric": col,
                "mean": mean,
                "std": float(np.nanstd(v, ddof=1)) if np.isfinite(v).sum() > 1 else math.nan,
                **{
                    f"q{int(round(p * 100)):02d}": float(x)
                    for p, x in zip(_QUANTILES, q, strict=True)
                },
                "ci_low": lo,
                "ci_high": hi,
                "n": int(np.isfinite(v).sum()),
            }
        )
    n = len(per_sample)
    for col in sorted(c for c in per_sample.columns if c.startswith("slack_fraction_")):
        k = int((per_sample[col].to_numpy() > 0).sum())
        lo, hi = clopper_pearson(k, n, confidence)
        rows.append(
            {
                "metric": "slack_probability_" + col.removeprefix("slack_fraction_"),
                "mean": k / n,
                "std": math.nan,
                "ci_low": lo,
                "ci_high": hi,
                "n": n,
            }
        )
    if "lost" in per_sample.columns:
        k = int(per_sample["lost"].to_numpy(dtype=bool).sum())
        lo, hi = clopper_pearson(k, n, confidence)
        rows.append(
            {
                "metric": "lost_probability",
                "mean": k / n,
                "std": math.nan,
                "ci_low": lo,
                "ci_high": hi,
                "n": n,
            }
        )
    return pd.DataFrame(rows)
