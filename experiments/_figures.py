"""Figures (matplotlib, Agg backend): the paper's two figures for a single run, their banded
Monte-Carlo versions, per-sample distributions, slack probabilities and sweep sensitivities.
Every function writes one PNG and returns its path."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = [
    "figure_position_error",
    "figure_tension",
    "figure_error_bands",
    "figure_tension_bands",
    "figure_maxima",
    "figure_slack",
    "figure_sensitivity",
]


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    """Save as PNG through a temporary file (a figure is never half written, and a file
    shared with an earlier version of the folder is replaced, not overwritten)."""
    from ._store import _atomic_write

    path = Path(path)
    fig.tight_layout()
    _atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    _plt().close(fig)
    return path


def figure_position_error(ts, ts_nominal, path: Path) -> Path:
    """Paper figure 1: positioning error (mm) over time, with and without uncertainty."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(ts["t_s"], 1e3 * ts["position_error_m"], lw=1, label="with uncertainty")
    if ts_nominal is not None:
        ax.plot(
            ts_nominal["t_s"],
            1e3 * ts_nominal["position_error_m"],
            lw=1,
            label="nominal (no uncertainty)",
        )
        ax.legend()
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error (mm)")
    ax.set_title("Positioning error")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def figure_tension(ts, path: Path, cable: int = 1, t_max: float = 3.0) -> Path:
    """Paper figure 2: tension of one cable and its optimal tension over the first t_max s."""
    plt = _plt()
    sel = ts["t_s"] <= t_max
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(ts["t_s"][sel], ts[f"tension_{cable}_N"][sel], lw=1, label=f"cable {cable}")
    ax.plot(ts["t_s"][sel], ts[f"optimal_tension_{cable}_N"][sel], lw=1, ls="--", label="optimal")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tension (N)")
    ax.set_title(f"Cable {cable} tension vs optimal")
    ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _band(ax, b, scale: float, label: str, color: str):
    t = b["t_s"].to_numpy()
    ax.fill_between(
        t, scale * b["q05"], scale * b["q95"], alpha=0.25, color=color, label=f"{label} 5-95 %"
    )
    if "q99" in b:
        ax.plot(t, scale * b["q99"], lw=0.7, ls=":", color=color, label=f"{label} 99 %")
    ax.plot(t, scale * b["q50"], lw=1, color=color, label=f"{label} median")


def _alive_panel(ax, b, n_samples: int | None) -> None:
    """The samples alive (a finite value) at each instant: the count the band statistics
    above are taken over."""
    t = b["t_s"].to_numpy()
    ax.plot(t, b["n_alive"].to_numpy(), lw=1, color="C3", drawstyle="steps-post")
    if n_samples:
        ax.axhline(n_samples, lw=0.7, ls=":", color="k")
        ax.set_ylim(0, 1.08 * n_samples)
    ax.set_ylabel("samples alive")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)


def _lost_note(b) -> str:
    """For bands without an alive count: where they turn NaN (a lost sample made every
    statistic NaN in results of older engines)."""
    q = b["q50"].to_numpy(dtype=float)
    if len(q) and not np.isfinite(q).all():
        t0 = float(b["t_s"].to_numpy()[np.argmax(~np.isfinite(q))])
        return f" (bands NaN from t = {t0:.3g} s: a sample was lost)"
    return ""


def figure_error_bands(bands, path: Path, n_samples: int | None = None, nominal=None) -> Path:
    """Figure 1 over the samples: position error quantile bands (mm) over time, and the
    run without uncertainty when given; below it, when the bands give it (``n_alive``), the
    number of samples alive at each instant."""
    plt = _plt()
    b = bands[bands["signal"] == "position_error_m"].sort_values("t_s")
    alive = "n_alive" in b and len(b)
    if alive:
        fig, (ax, ax2) = plt.subplots(
            2, 1, figsize=(7, 4.6), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
        )
    else:
        fig, ax = plt.subplots(figsize=(7, 3.5))
    _band(ax, b, 1e3, "error", "C0")
    if nominal is not None:
        ax.plot(
            nominal["t_s"],
            1e3 * nominal["position_error_m"],
            lw=1,
            color="k",
            label="without uncertainty",
        )
    ax.set_ylabel("position error (mm)")
    title = "Positioning error" + (f" over {n_samples} samples" if n_samples else "")
    if alive:
        fewest = int(b["n_alive"].min())
        if n_samples and fewest < n_samples:
            title += f" ({fewest} alive at the fewest)"
        _alive_panel(ax2, b, n_samples)
    else:
        ax.set_xlabel("time (s)")
        title += _lost_note(b)
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def figure_tension_bands(
    bands, optimal, path: Path, cable: int = 1, t_max: float = 3.0, nominal=None
):
    """Figure 2 over the samples: one cable's tension bands vs its optimal tension, and the
    tension without uncertainty when given."""
    plt = _plt()
    b = bands[(bands["signal"] == f"tension_{cable}_N") & (bands["t_s"] <= t_max)]
    b = b.sort_values("t_s")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    _band(ax, b, 1.0, "tension", "C1")
    if nominal is not None and f"tension_{cable}_N" in nominal:
        n = nominal[nominal["t_s"] <= t_max]
        # wide beneath the optimal's dashes: the two often agree to a fraction of a newton
        ax.plot(
            n["t_s"], n[f"tension_{cable}_N"], lw=3, alpha=0.6, color="C2",
            label="without uncertainty",
        )  # fmt: skip
    col = f"optimal_tension_{cable}_N"
    if optimal is not None and col in optimal:
        o = optimal[optimal["t_s"] <= t_max]
        ax.plot(o["t_s"], o[col], lw=1, ls="--", color="k", label="optimal")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tension (N)")
    title = f"Cable {cable} tension vs optimal"
    if "n_alive" in b and len(b):
        fewest = int(b["n_alive"].min())
        title += f" (bands over the samples alive: {fewest} at the fewest)"
    else:
        title += _lost_note(b)
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


_MAXIMA = (
    ("max_position_error_m", 1e3, "max position error (mm)"),
    ("max_tension_deviation_N", 1.0, "max tension deviation (N)"),
    ("max_tension_deviation_pct", 1.0, "max tension deviation (% of optimal)"),
    ("configuration_changes", 1.0, "configuration changes (count)"),
)


def figure_maxima(per_sample, path: Path) -> Path:
    """Histograms of the per-sample maxima."""
    plt = _plt()
    cols = [c for c in _MAXIMA if c[0] in per_sample]
    fig, axes = plt.subplots(1, len(cols), figsize=(3.2 * len(cols), 3), squeeze=False)
    for ax, (col, scale, label) in zip(axes[0], cols, strict=True):
        x = scale * per_sample[col].to_numpy(dtype=float)
        ax.hist(x[np.isfinite(x)], bins=30, color="C2")
        ax.set_xlabel(label)
        ax.set_ylabel("samples")
    return _save(fig, path)


def figure_slack(slack, path: Path) -> Path:
    """Probability that each cable goes slack at least once, with exact 95 % intervals."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3))
    x = slack["cable"].to_numpy()
    p = slack["probability"].to_numpy()
    err = np.vstack([p - slack["ci_low"].to_numpy(), slack["ci_high"].to_numpy() - p])
    ax.bar(x, p, color="C3", alpha=0.7)
    ax.errorbar(x, p, yerr=err, fmt="none", color="k", capsize=3)
    ax.set_xlabel("cable")
    ax.set_ylabel("P(slack at least once)")
    ax.set_ylim(0, 1.05)
    ax.set_xticks(x)
    return _save(fig, path)


def figure_sensitivity(table, param: str, metric: str, label: str, path: Path) -> Path:
    """A headline metric (mean and 95 % CI over samples) against one swept parameter."""
    plt = _plt()
    t = table.sort_values(param)
    x = t[param].to_numpy(dtype=float)
    y = t["mean"].to_numpy(dtype=float)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    if "ci_low" in t and np.isfinite(t["ci_low"].to_numpy(dtype=float)).any():
        err = np.vstack([y - t["ci_low"].to_numpy(float), t["ci_high"].to_numpy(float) - y])
        ax.errorbar(x, y, yerr=err, fmt="o-", capsize=3)
    else:
        ax.plot(x, y, "o-")
    if np.all(x > 0) and x.max() / x.min() >= 50:
        ax.set_xscale("log")
    ax.set_xlabel(param)
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)
    return _save(fig, path)
