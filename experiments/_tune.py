"""`cdpr-mc tune`: the config checks of a `tune` block, the tuning run into a result folder
(history, best settings as a ready-to-run config, before/after figures on held-out samples
with confidence intervals, sensitivity), its figures and its report section. Layout of the
folder: docs/experiments.md."""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, get_args

import numpy as np

from ._config import build
from ._schema import FigureName, StudyConfig
from ._shipped import robot_file
from ._store import manifest_base, write_json, write_table

__all__ = ["run_tune", "report_tune", "risk_ci", "best_config"]

# the figures a tuning objective or constraint may name: the schema's list
FIGURES = get_args(FigureName)
BOOTSTRAP = 2000


# ------------------------------------------------------------------ config checks


# ------------------------------------------------------------------ statistics


def risk_ci(values, measure: str, level: float, confidence: float = 0.95, seed: int = 0):
    """A risk measure of per-sample values and its confidence interval: (value, lo, hi).
    The mean with its normal interval; a quantile or a CVaR with a bootstrap percentile
    interval (BOOTSTRAP resamples, seeded). Of the finite values: lost samples (NaN) are
    left out (and counted in the held-out table)."""
    import cdpr_jax

    x = np.asarray(values, float)
    x = x[np.isfinite(x)]  # lost samples are counted by the caller, not averaged in
    if x.size < 2:
        return math.nan, math.nan, math.nan
    if measure == "mean":
        return cdpr_jax.mean_ci(x, confidence)
    value = float(cdpr_jax.risk(x, measure, level))
    idx = np.random.default_rng(seed).integers(0, x.size, (BOOTSTRAP, x.size))
    boot = np.asarray([float(cdpr_jax.risk(x[i], measure, level)) for i in idx])
    a = (1.0 - confidence) / 2.0
    return value, float(np.quantile(boot, a)), float(np.quantile(boot, 1.0 - a))


def _paired_change(before, after, measure, level, confidence=0.95, seed=0):
    """after - before of a risk measure on the same samples, with its interval (normal of
    the paired differences for the mean; a paired bootstrap otherwise)."""
    import cdpr_jax

    b, a = np.asarray(before, float), np.asarray(after, float)
    both = np.isfinite(b) & np.isfinite(a)  # the samples lost in neither run
    b, a = b[both], a[both]
    if b.size < 2:
        return math.nan, math.nan, math.nan
    if measure == "mean":
        return cdpr_jax.mean_ci(a - b, confidence)
    diff = float(cdpr_jax.risk(a, measure, level)) - float(cdpr_jax.risk(b, measure, level))
    idx = np.random.default_rng(seed).integers(0, a.size, (BOOTSTRAP, a.size))
    boot = np.asarray(
        [
            float(cdpr_jax.risk(a[i], measure, level)) - float(cdpr_jax.risk(b[i], measure, level))
            for i in idx
        ]
    )
    q = (1.0 - confidence) / 2.0
    return diff, float(np.quantile(boot, q)), float(np.quantile(boot, 1.0 - q))


# ------------------------------------------------------------------ the run


def best_config(config: StudyConfig, raw: dict[str, Any], best: dict[str, float]) -> dict:
    """The study file's content with the tuned settings in place (controller gains, tau_min,
    velocity_limit; uncertainty.stiffness_assumed, with uncertainty.stiffness_nominal set to
    the real cables' nominal so that they do not move with it), the robot file as an absolute
    path, no `tune` block, and the `montecarlo` block with the held-out comparison's samples
    and seed (fresh samples, not the tuning's): a config that `cdpr-mc run` runs as it is."""
    data = copy.deepcopy(raw)
    data.pop("tune", None)
    data.pop("sweep", None)
    path = robot_file(config)
    if path is not None:
        if isinstance(data.get("robot"), dict):
            data["robot"]["file"] = str(path)
        else:
            data["robot"] = str(path)
    controller = data.setdefault("controller", {}) or {}
    data["controller"] = controller
    for name in ("proportional_gain", "velocity_gain", "tau_min", "velocity_limit"):
        if name in best:
            controller[name] = float(best[name])
    if "stiffness_assumed" in best:
        u = data.setdefault("uncertainty", {}) or {}
        data["uncertainty"] = u
        if u.get("stiffness_nominal") is None:
            # the real cables keep their nominal: only the controller's K was tuned
            real = build(config).real_nominal
            u["stiffness_nominal"] = (
                float(real[0]) if np.all(real == real[0]) else [float(k) for k in real]
            )
        u["stiffness_assumed"] = float(best["stiffness_assumed"])
    # the held-out comparison's samples and seed (its other fields as the study had them):
    # a run of it is judged on samples the tuning never saw, not on its training samples
    h = config.tune.heldout
    data["montecarlo"] = {**(data.get("montecarlo") or {}), "samples": h.samples, "seed": h.seed}
    data["name"] = f"{config.name or 'study'}_tuned"
    data["description"] = (
        f"{config.name or 'the study'} with the settings found by cdpr-mc tune: "
        + ", ".join(f"{k} = {v:.6g}" for k, v in best.items())
    )
    return data


def _heldout(cdpr_jax, study, config: StudyConfig, key, progress: bool):
    mc = config.montecarlo
    opts = {}
    if mc is not None:
        opts = {"chunk_steps": mc.chunk_steps, "band_stride": mc.band_stride}
    return cdpr_jax.run_montecarlo(
        study,
        config.tune.heldout.samples,
        key,
        trace_samples=(),
        record_capacity=0,
        progress=progress,
        **opts,
    )


def _risks(t):
    """(label, figure, measure, level) of the objective and each constraint."""
    o = t.objective
    out = [("objective", o.figure, o.risk, o.level)]
    out += [(f"constraint {i + 1}", c.figure, c.risk, c.level) for i, c in enumerate(t.constraints)]
    return out


def run_tune(
    config: StudyConfig,
    raw: dict[str, Any],
    folder: Path,
    *,
    progress: bool = True,
    status: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Tune the study's `tune.variables` (cdpr_jax.tune), compare the study and the tuned
    settings on held-out samples (run_montecarlo, a fresh seed), and run the sensitivity
    analysis at the tuned settings; write everything into `folder`. ``status`` receives a
    line as each stage starts (its compilations take minutes on a CPU)."""
    status = status or (lambda s: None)
    import jax
    import pandas as pd
    import yaml

    import cdpr_jax

    folder = Path(folder)
    t = config.tune
    b = build(config)
    study = b.study()
    variables = [
        cdpr_jax.Variable(name, v.lower, v.upper, v.initial, v.scale)
        for name, v in t.variables.items()
    ]
    o = t.objective
    objective = cdpr_jax.Objective(o.figure, o.risk, o.level, o.temperature)
    constraints = [
        cdpr_jax.Constraint(c.figure, c.limit, c.risk, c.level, c.weight, c.temperature)
        for c in t.constraints
    ]
    status(
        f"tuning {', '.join(t.variables)} on {t.samples} samples, at most "
        f"{t.optimiser.steps} steps of {t.optimiser.name}; compiling the gradient program "
        "first (1-3 min on CPU) ..."
    )
    t0 = time.perf_counter()
    result = cdpr_jax.tune(
        study,
        variables,
        objective,
        constraints,
        n_samples=t.samples,
        key=jax.random.key(t.seed),
        optimiser=t.optimiser.name,
        learning_rate=t.optimiser.learning_rate,
        steps=t.optimiser.steps,
        patience=t.optimiser.patience,
        tolerance=t.optimiser.tolerance,
        progress=progress,
    )
    tune_s = time.perf_counter() - t0
    write_table(folder / "history.parquet", result.history)
    tuned = cdpr_jax.tuned_study(study, result.best)

    status(
        f"{len(result.history)} evaluations ({len(result.history) - 1} steps) in {tune_s:.0f} s;"
        " the held-out comparison: the study and "
        f"the tuned settings on {t.heldout.samples} fresh samples ..."
    )
    t0 = time.perf_counter()
    key = jax.random.key(t.heldout.seed)
    runs = {
        "before": _heldout(cdpr_jax, study, config, key, progress),
        "after": _heldout(cdpr_jax, tuned, config, key, progress),
    }
    heldout_s = time.perf_counter() - t0
    cols = ["sample_id", *FIGURES, "configuration_changes", "lost_steps"]
    table = pd.concat(
        [r.per_sample[cols].assign(setting=name) for name, r in runs.items()], ignore_index=True
    )
    write_table(folder / "heldout.parquet", table)
    rows = []
    risks = _risks(t) + [("figure", f, "mean", 0.5) for f in FIGURES]
    for label, figure, measure, level in risks:
        before = runs["before"].per_sample[figure].to_numpy(float)
        after = runs["after"].per_sample[figure].to_numpy(float)
        vb, lb, hb = risk_ci(before, measure, level)
        va, la, ha = risk_ci(after, measure, level)
        d, ld, hd = _paired_change(before, after, measure, level)
        rows.append(
            {
                "role": label,
                "figure": figure,
                "risk": measure if measure == "mean" else f"{measure} {level:g}",
                "before": vb,
                "before_ci_low": lb,
                "before_ci_high": hb,
                "after": va,
                "after_ci_low": la,
                "after_ci_high": ha,
                "change": d,
                "change_ci_low": ld,
                "change_ci_high": hd,
                "change_pct": 100.0 * d / vb if vb else math.nan,
                "lost_before": int(np.sum(~np.isfinite(before))),
                "lost_after": int(np.sum(~np.isfinite(after))),
            }
        )
    summary_table = pd.DataFrame(rows)
    write_table(folder / "heldout_summary.parquet", summary_table)

    sens_s = 0.0
    if t.sensitivity.enabled:
        s = t.sensitivity
        status(
            f"the sensitivity at the tuned settings: gradients on {s.samples} samples (a "
            "forward-mode program to compile), Sobol indices ..."
        )
        figures = s.figures or list(dict.fromkeys([o.figure, *(c.figure for c in t.constraints)]))
        t0 = time.perf_counter()
        grads = cdpr_jax.gradient_sensitivity(tuned, s.samples, jax.random.key(s.seed), figures)
        write_table(folder / "sensitivity_gradients.parquet", grads)
        if cdpr_jax.sobol_inputs(tuned):
            sobol = cdpr_jax.sobol_indices(
                tuned, s.sobol_base, jax.random.key(s.seed), figures, seed=s.seed
            )
            write_table(folder / "sobol.parquet", sobol)
        sens_s = time.perf_counter() - t0

    best = best_config(config, raw, result.best)
    text = yaml.safe_dump(best, sort_keys=False)
    (folder / "best_config.yaml").write_text(
        "# The settings found by cdpr-mc tune; run: cdpr-mc run best_config.yaml --out DIR\n" + text
    )
    objective_row = summary_table.iloc[0]
    manifest = manifest_base(config, kind="tune")
    manifest.update(
        initial=result.initial,
        best=result.best,
        best_step=result.best_step,
        training_samples_lost=result.dropped_samples,
        steps=len(result.history),
        stop_reason=result.stop_reason,
        objective=objective.label(),
        temperature=objective.smoothing,
        training={"samples": t.samples, "seed": t.seed},
        heldout={"samples": t.heldout.samples, "seed": t.heldout.seed},
        timings={
            "tune_s": tune_s,
            "first_step_s": result.timings["compile_s"],
            "step_s": result.timings["step_s"],
            "heldout_s": heldout_s,
            "sensitivity_s": sens_s,
        },
    )
    write_json(folder / "manifest.json", manifest)
    if config.outputs.figures:
        fig_dir = folder / "figures"
        fig_dir.mkdir(exist_ok=True)
        figure_history(result.history, fig_dir / "tune_history.png", objective.label())
        figure_distributions(table, [r[1] for r in _risks(t)], fig_dir / "tune_heldout.png")
    return {
        "best": {k: round(v, 6) for k, v in result.best.items()},
        "stop": result.stop_reason,
        f"held-out {objective_row['risk']} of {objective_row['figure']}": (
            f"{objective_row['before']:.4g} -> {objective_row['after']:.4g} "
            f"({objective_row['change_pct']:+.1f} %)"
        ),
    }


# ------------------------------------------------------------------ figures


def _axis_label(name: str, what: str | None = None) -> str:
    """`what` (default `name`) with the unit of `name` (a figure or a variable)."""
    from cdpr_jax.design.objective import unit_of

    unit = unit_of(name)
    what = name if what is None else what
    return what if unit is None else f"{what} ({unit})"


def figure_history(history, path: Path, objective: str | None = None) -> Path:
    """The objective (smoothed and exact) and the variables over the iterations.
    objective: its label (`Objective.label()`, the manifest's `objective`: "CVaR 0.9 of
    max_tension_deviation_pct"), which names its figure and so its unit."""
    from matplotlib.ticker import MaxNLocator

    from ._figures import _plt, _save

    plt = _plt()
    label = "objective"
    if objective:
        label = _axis_label(objective.split()[-1], "objective")
    names = [c.removeprefix("grad_") for c in history.columns if c.startswith("grad_")]
    fig, axes = plt.subplots(1, 1 + len(names), figsize=(3.6 * (1 + len(names)), 3.2))
    ax = axes[0]
    ax.plot(history["step"], history["objective"], "o-", ms=3, label="smoothed (the gradient's)")
    ax.plot(history["step"], history["objective_exact"], "s-", ms=3, label="exact")
    ax.set_xlabel("iteration")
    ax.set_ylabel(label)
    if objective:
        penalties = any(c.startswith("constraint_") for c in history.columns)
        ax.set_title(objective + (" + constraint penalties" if penalties else ""), fontsize=8)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    for ax, name in zip(axes[1:], names, strict=True):
        ax.plot(history["step"], history[name], "o-", ms=3, color="C2")
        ax.set_xlabel("iteration")
        ax.set_ylabel(_axis_label(name))
        ax.grid(alpha=0.3)
    for ax in axes:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    return _save(fig, path)


def figure_distributions(table, figures, path: Path) -> Path:
    """Per-sample distributions of the figures before and after tuning (held-out samples)."""
    from ._figures import _plt, _save

    plt = _plt()
    figures = list(dict.fromkeys(figures))
    fig, axes = plt.subplots(1, len(figures), figsize=(4.2 * len(figures), 3.2), squeeze=False)
    for ax, f in zip(axes[0], figures, strict=True):
        for setting, colour in (("before", "C0"), ("after", "C1")):
            x = table.loc[table["setting"] == setting, f].to_numpy(float)
            x = x[np.isfinite(x)]
            ax.hist(x, bins=30, alpha=0.5, color=colour, label=setting)
        ax.set_xlabel(_axis_label(f))
        ax.set_ylabel("samples")
        ax.legend(fontsize=8)
    return _save(fig, path)


def figure_gradients(grads, path: Path) -> Path:
    """Change of each mean figure for a 1 % change of each input, with its CI."""
    from ._figures import _plt, _save

    plt = _plt()
    figures = list(dict.fromkeys(grads["figure"]))
    fig, axes = plt.subplots(1, len(figures), figsize=(5 * len(figures), 3.4), squeeze=False)
    for ax, f in zip(axes[0], figures, strict=True):
        g = grads[grads["figure"] == f]
        scale = g["input_value"].to_numpy(float) / 100.0  # per_pct = derivative x value / 100
        y = g["per_pct"].to_numpy(float)
        err = np.abs(np.vstack([g["derivative"] - g["ci_low"], g["ci_high"] - g["derivative"]]))
        ax.bar(np.arange(len(g)), y, color="C4", alpha=0.8)
        ax.errorbar(np.arange(len(g)), y, yerr=err * np.abs(scale), fmt="none", color="k")
        ax.set_xticks(np.arange(len(g)), g["input"], rotation=60, fontsize=7)
        ax.set_ylabel(_axis_label(f, f"change of mean {f}") + "\nper 1 % of the input")
        ax.axhline(0.0, color="k", lw=0.5)
    return _save(fig, path)


def figure_sobol(sobol, path: Path) -> Path:
    """First-order and total Sobol indices per input, with SALib's bootstrap intervals."""
    from ._figures import _plt, _save

    plt = _plt()
    figures = list(dict.fromkeys(sobol["figure"]))
    fig, axes = plt.subplots(1, len(figures), figsize=(5 * len(figures), 3.4), squeeze=False)
    for ax, f in zip(axes[0], figures, strict=True):
        s = sobol[sobol["figure"] == f]
        x = np.arange(len(s))
        ax.bar(x - 0.2, s["S1"], 0.4, yerr=s["S1_conf"], label="first order S1", color="C0")
        ax.bar(x + 0.2, s["ST"], 0.4, yerr=s["ST_conf"], label="total ST", color="C3")
        ax.set_xticks(x, s["input"], rotation=60, fontsize=7)
        ax.set_ylabel("Sobol index")
        ax.set_title(f, fontsize=9)
        ax.legend(fontsize=7)
    return _save(fig, path)


# ------------------------------------------------------------------ report


def report_tune(doc, res, fig_dir: Path) -> None:
    """The report section of a tune folder (`experiments._report.make_report`)."""
    import pandas as pd

    m = res.manifest
    doc.h(2, "Tuning")
    smoothing = (
        "a mean figure, not smoothed"
        if m.get("temperature") is None
        else f"its maxima smoothed for the gradient by log-sum-exp at temperature "
        f"{m['temperature']:g} in the figure's unit; the exact figures are reported"
    )
    doc.p(
        f"Objective: {m['objective']} over {m['training']['samples']} training samples (seed "
        f"{m['training']['seed']}, the same at every iteration, "
        f"{m.get('training_samples_lost', 0)} of them lost at the start and left out; "
        f"{smoothing}). {m['steps']} "
        f"iterations, best at {m['best_step']}; stopped: {m['stop_reason']}."
    )
    bounds = (m.get("config", {}).get("tune") or {}).get("variables", {})
    doc.table(
        pd.DataFrame(
            [
                {
                    "variable": k,
                    "lower": bounds.get(k, {}).get("lower"),
                    "upper": bounds.get(k, {}).get("upper"),
                    "start": m["initial"][k],
                    "best": m["best"][k],
                }
                for k in m["best"]
            ]
        )
    )
    h = res.tables.get("history")
    if h is not None:
        path = figure_history(h, fig_dir / "report_tune_history.png", m.get("objective"))
        doc.fig(path, "Objective and settings")
    s = res.tables.get("heldout_summary")
    if s is not None:
        ho = m["heldout"]
        doc.h(3, f"Held-out comparison ({ho['samples']} fresh samples, seed {ho['seed']})")
        doc.p(
            "The study's settings (before) and the tuned ones (after) on the same fresh samples, "
            "exact figures; 95 % intervals: normal for means, bootstrap for quantiles and CVaR; "
            "the change is paired (same samples). Lost samples (no equilibrium on the run's "
            "branch: NaN figures) are counted and left out."
        )

        def ci(lo, hi):
            return [f"[{x:.4g}, {y:.4g}]" for x, y in zip(s[lo], s[hi], strict=True)]

        cols = ["role", "figure", "risk", "before", "after", "change", "change_pct"]
        cols += ["lost_before", "lost_after"]
        doc.table(
            s[cols].assign(
                before_ci=ci("before_ci_low", "before_ci_high"),
                after_ci=ci("after_ci_low", "after_ci_high"),
                change_ci=ci("change_ci_low", "change_ci_high"),
            )
        )
        table = res.tables.get("heldout")
        if table is not None:
            figures = list(s.loc[s["role"] != "figure", "figure"])
            doc.fig(
                figure_distributions(table, figures, fig_dir / "report_tune_heldout.png"),
                "Per-sample distributions before and after tuning (held-out samples)",
            )
    g = res.tables.get("sensitivity_gradients")
    if g is not None:
        doc.h(3, "Sensitivity: gradients of the mean figures at the tuned settings")
        doc.p(
            "d mean / d input over fixed samples (forward mode): per N/m of one cable's real "
            "stiffness in every sample, per unit of the error model for its bounds; 95 % normal "
            "intervals over the samples; per_pct: the change of the mean for a 1 % change of "
            "the input."
        )
        doc.table(g[["input", "figure", "mean", "derivative", "ci_low", "ci_high", "per_pct"]])
        doc.fig(figure_gradients(g, fig_dir / "report_tune_gradients.png"), "Gradient sensitivity")
    sob = res.tables.get("sobol")
    if sob is not None:
        doc.h(3, "Sensitivity: Sobol indices of the uncertain inputs at the tuned settings")
        doc.p(
            "First-order (S1) and total (ST) indices, SALib's estimators on the Saltelli design "
            "run by the engine's step; conf: half-width of the bootstrap 95 % interval. "
            "measurement_error is the realisation of the whole error sequence of a run."
        )
        doc.table(sob[["input", "figure", "S1", "S1_conf", "ST", "ST_conf"]])
        doc.fig(figure_sobol(sob, fig_dir / "report_tune_sobol.png"), "Sobol indices")
