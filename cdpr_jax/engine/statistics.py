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
    """Exact (Clopper-Pearson) binomial confidence interval for a proportion k / n.

    The bounds solve P(Binom(n, lo) >= k) = alpha / 2 and P(Binom(n, hi) <= k) = alpha / 2
    (the Beta quantiles of the textbook form), in closed form where k = 0 or k = n
    (hi = 1 - (alpha / 2)^(1/n), lo = (alpha / 2)^(1/n)), else by bisection on the binomial
    tail summed in float64 from log-pmfs (min(k, n - k) + 1 terms, by the symmetry k -> n - k):
    fast for the hundreds of thousands of steps a certification counts (the incomplete beta
    of mpmath took minutes there), to about 1e-12 relative."""
    alpha = 1.0 - confidence
    k, n = int(k), int(n)
    if n <= 0:
        return math.nan, math.nan
    if not 0 <= k <= n:
        raise ValueError(f"clopper_pearson: need 0 <= k <= n, got k={k}, n={n}")
    if 2 * k > n:  # the interval of the complementary proportion, reflected
        lo_c, hi_c = clopper_pearson(n - k, n, confidence)
        return 1.0 - hi_c, 1.0 - lo_c
    lo = 0.0 if k == 0 else _binomial_root(n, k - 1, 1.0 - alpha / 2)
    hi = 1.0 - (alpha / 2) ** (1.0 / n) if k == 0 else _binomial_root(n, k, alpha / 2)
    return lo, hi


def _binomial_root(n: int, k: int, q: float) -> float:
    """The p in (0, 1) where P(Binom(n, p) <= k) = q (the tail falls as p grows)."""
    j = np.arange(k + 1, dtype=float)
    # log C(n, j) by its recurrence log C(n, j) = log C(n, j - 1) + log((n - j + 1) / j)
    log_c = np.concatenate([[0.0], np.cumsum(np.log((n - j[1:] + 1.0) / j[1:]))])

    def cdf(p):
        logpmf = log_c + j * math.log(p) + (n - j) * math.log1p(-p)
        top = float(np.max(logpmf))
        return math.exp(top) * float(np.sum(np.exp(logpmf - top)))

    lo_, hi_ = 0.0, 1.0
    for _ in range(200):
        mid = 0.5 * (lo_ + hi_)
        if mid <= lo_ or mid >= hi_:
            break
        if cdf(mid) > q:
            lo_ = mid
        else:
            hi_ = mid
    return 0.5 * (lo_ + hi_)


def summarize(per_sample, confidence: float = 0.95):
    """Summary table: one row per scalar metric (mean, std, quantiles, CI of the mean), and one
    row per cable for the probability that it goes slack at least once, and one for the
    probability that a sample is lost (exact binomial CIs). A lost sample (column `lost`) is
    left out of every row but `lost_steps` and the loss probability: its counts and slack
    fractions stop where it was lost, so they would bias the rest (its maxima and means are
    NaN anyway). The figures of a metric are over the samples not lost where it is finite
    (its n); the loss columns (lost, lost_at_s, loss_reason, loss_distance_m) are summarised
    by the last row only."""
    import pandas as pd

    everyone = per_sample
    if "lost" in per_sample.columns:
        per_sample = per_sample[~per_sample["lost"].to_numpy(dtype=bool)]
    rows = []
    skip = {"sample_id", "lost", "lost_at_s", "loss_reason", "loss_distance_m"}
    for col in per_sample.columns:
        if col in skip or col.startswith("stiffness_") or col.startswith("slack_fraction_"):
            continue
        table = everyone if col == "lost_steps" else per_sample
        v = table[col].to_numpy(dtype=float)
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
                "mean": k / n if n else math.nan,
                "std": math.nan,
                "ci_low": lo,
                "ci_high": hi,
                "n": n,
            }
        )
    if "lost" in everyone.columns:
        n = len(everyone)
        k = int(everyone["lost"].to_numpy(dtype=bool).sum())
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
