"""Reports of a result folder: ``report.md`` (figures as PNG files beside it) and a
self-contained ``report.html`` (figures embedded as base64 PNG).

A report is a list of blocks (headings, paragraphs, tables, figures) rendered twice. Statistics
are computed here from ``per_sample`` (means with normal 95 % intervals, slack probabilities
with exact Clopper-Pearson intervals), so a report does not depend on the layout of
``summary.parquet``.
"""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path
from typing import Any

from ._figures import (
    figure_error_bands,
    figure_maxima,
    figure_position_error,
    figure_sensitivity,
    figure_slack,
    figure_tension,
    figure_tension_bands,
)
from ._stats import clopper_pearson, describe, mean_ci
from ._store import Results, load

__all__ = ["make_report"]

HEADLINE = {
    "max_position_error_m": "max position error (m)",
    "mean_position_error_m": "mean position error (m)",
    "max_tension_deviation_N": "max tension deviation (N)",
    "mean_tension_deviation_N": "mean tension deviation (N)",
    "max_tension_deviation_pct": "max tension deviation (%)",
    "mean_tension_deviation_pct": "mean tension deviation (%)",
    "configuration_changes": "configuration changes",
}


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float | int) and not isinstance(v, bool):
        if isinstance(v, float) and math.isnan(v):
            return "-"
        return f"{v:.4g}"
    return str(v)


class _Doc:
    def __init__(self, folder: Path):
        self.folder, self.blocks = folder, []

    def h(self, level: int, text: str):
        self.blocks.append(("h", level, text))

    def p(self, text: str):
        self.blocks.append(("p", text))

    def table(self, df):
        self.blocks.append(("table", df))

    def fig(self, path: Path, caption: str):
        self.blocks.append(("fig", Path(path), caption))

    def markdown(self) -> str:
        out = []
        for b in self.blocks:
            if b[0] == "h":
                out.append("#" * b[1] + " " + b[2])
            elif b[0] == "p":
                out.append(b[1])
            elif b[0] == "table":
                df = b[1]
                cols = [str(c) for c in df.columns]
                rows = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
                for rec in df.itertuples(index=False):
                    rows.append("| " + " | ".join(_fmt(v) for v in rec) + " |")
                out.append("\n".join(rows))
            else:
                out.append(f"![{b[2]}]({b[1].relative_to(self.folder).as_posix()})\n\n*{b[2]}*")
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        out = [
            "<!doctype html><html><head><meta charset='utf-8'>",
            f"<title>{html.escape(title)}</title><style>body{{font-family:sans-serif;"
            "max-width:960px;margin:auto}table{border-collapse:collapse}td,th{border:1px solid"
            " #ccc;padding:2px 6px;text-align:right}img{max-width:100%}</style></head><body>",
        ]
        for b in self.blocks:
            if b[0] == "h":
                out.append(f"<h{b[1]}>{html.escape(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                out.append(f"<p>{html.escape(b[1])}</p>")
            elif b[0] == "table":
                df = b[1]
                head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
                body = "".join(
                    "<tr>" + "".join(f"<td>{html.escape(_fmt(v))}</td>" for v in rec) + "</tr>"
                    for rec in df.itertuples(index=False)
                )
                out.append(f"<table><tr>{head}</tr>{body}</table>")
            else:
                data = base64.b64encode(b[1].read_bytes()).decode()
                out.append(
                    f"<figure><img alt='{html.escape(b[2])}' src='data:image/png;base64,{data}'>"
                    f"<figcaption>{html.escape(b[2])}</figcaption></figure>"
                )
        out.append("</body></html>")
        return "\n".join(out)


def _config_summary(doc: _Doc, manifest: dict[str, Any]) -> None:
    import pandas as pd

    cfg = manifest.get("config", {})
    rows = []
    for block in ("robot", "trajectory", "controller", "uncertainty", "montecarlo"):
        value = cfg.get(block)
        if not isinstance(value, dict):
            continue
        for k, v in _flatten(value, block):
            if k.endswith(("exit_points", "platform_points")):
                continue
            rows.append({"field": k, "value": str(v)})
    doc.h(2, "Configuration")
    doc.p(
        f"Source: {manifest.get('source')}; created {manifest.get('created')}; versions: "
        + ", ".join(f"{k} {v}" for k, v in manifest.get("versions", {}).items())
    )
    doc.table(pd.DataFrame(rows))


def _flatten(d: dict[str, Any], prefix: str):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flatten(v, f"{prefix}.{k}")
        elif v is not None:
            yield f"{prefix}.{k}", v


def slack_table(per_sample):
    """Per cable: probability that the cable goes slack at least once, with exact 95 % CI."""
    import pandas as pd

    rows = []
    n = len(per_sample)
    i = 1
    while f"slack_fraction_{i}" in per_sample:
        k = int((per_sample[f"slack_fraction_{i}"] > 0).sum())
        p, lo, hi = clopper_pearson(k, n)
        rows.append({"cable": i, "slack_samples": k, "probability": p, "ci_low": lo, "ci_high": hi})
        i += 1
    return pd.DataFrame(rows)


def _report_run(doc: _Doc, res: Results, fig_dir: Path) -> None:
    import pandas as pd

    m = res.metrics or {}
    doc.h(2, "Metrics (single run)")
    rows = [{"metric": HEADLINE.get(k, k), "value": m[k]} for k in HEADLINE if k in m]
    if "slack_fraction" in m:
        rows.append(
            {
                "metric": "slack fraction per cable",
                "value": ", ".join(f"{x:.3g}" for x in m["slack_fraction"]),
            }
        )
    doc.table(pd.DataFrame(rows))
    ts = res.tables.get("timeseries")
    if ts is not None:
        p1 = figure_position_error(
            ts, res.tables.get("timeseries_nominal"), fig_dir / "report_fig1_position_error.png"
        )
        doc.fig(p1, "Positioning error over time, with uncertainty and nominal (paper Fig. 1)")
        p2 = figure_tension(ts, fig_dir / "report_fig2_cable1_tension.png")
        doc.fig(p2, "Cable 1 tension and its optimal over the first 3 s (paper Fig. 2)")


def _report_mc(doc: _Doc, res: Results, fig_dir: Path, prefix: str = "") -> None:
    ps = res["per_sample"]
    n = len(ps)
    doc.h(2, f"Monte-Carlo statistics ({n} samples)")
    cols = [c for c in HEADLINE if c in ps]
    doc.p("Mean with its 95 % normal confidence interval, and quantiles over the samples (SI).")
    doc.table(describe(ps, cols))
    nominal_path = Path(res.path) / "nominal_metrics.json"
    if nominal_path.exists():
        import json

        import pandas as pd

        nom = json.loads(nominal_path.read_text())
        rows = []
        for c in cols:
            mean, lo, hi = mean_ci(ps[c])
            rows.append(
                {
                    "metric": HEADLINE[c],
                    "without uncertainty": nom[c],
                    "with uncertainty: mean": mean,
                    "95 % CI": f"[{lo:.4g}, {hi:.4g}]",
                    "ratio": mean / nom[c] if nom[c] else float("nan"),
                }
            )
        doc.h(3, "The paper's comparison: without vs with uncertainty")
        doc.p(
            "The same trajectory and controller without uncertainty (real stiffness = assumed, "
            "no measurement error) next to the Monte-Carlo mean over the samples."
        )
        doc.table(pd.DataFrame(rows))
    slack = slack_table(ps)
    if len(slack):
        doc.h(3, "Slack probability per cable (exact 95 % Clopper-Pearson intervals)")
        doc.table(slack)
        doc.fig(
            figure_slack(slack, fig_dir / f"{prefix}slack.png"),
            "Probability that each cable goes slack at least once",
        )
    if "bands" in res:
        doc.fig(
            figure_error_bands(
                res["bands"], fig_dir / f"{prefix}error_bands.png", n, res.tables.get("nominal")
            ),
            "Positioning error over time: median, 5-95 % band and 99 % quantile, and the run "
            "without uncertainty",
        )
        doc.fig(
            figure_tension_bands(
                res["bands"],
                res.tables.get("optimal"),
                fig_dir / f"{prefix}tension_bands.png",
                nominal=res.tables.get("nominal"),
            ),
            "Cable 1 tension bands and its optimal tension over the first 3 s",
        )
    doc.fig(figure_maxima(ps, fig_dir / f"{prefix}maxima.png"), "Per-sample maxima")
    fc = res.manifest.get("flag_counts")
    if fc:
        import pandas as pd

        doc.h(3, "Flagged steps")
        doc.table(pd.DataFrame([{"count": k, "value": v} for k, v in fc.items()]))
    _certification(doc, res)


def _certification(doc: _Doc, res: Results) -> None:
    import pandas as pd

    doc.h(2, "Certification")
    c = res.certification
    if c is None:
        doc.p("Not run (enable `certification` in the config, or run `cdpr-mc certify DIR`).")
        return
    lo, hi = c["refuted_fraction_ci95"]
    doc.p(
        f"{c['flagged_steps']} steps flagged, {c['records_kept']} records kept "
        f"({c['records_dropped']} dropped"
        + (
            f", {c['records_lost']} from samples lost before the step, not verified"
            if c.get("records_lost")
            else ""
        )
        + f"), {c['verified']} verified"
        + (" (a random subset drawn with the config seed)" if c["subset"] else "")
        + f": {c['certified']} certified, {c['refuted']} refuted, {c['undecided']} undecided. "
        f"Refuted fraction {_fmt(c['refuted_fraction'])} (95 % CI [{_fmt(lo)}, {_fmt(hi)}]). "
        f"Largest gap between the float result and the certified enclosure: "
        f"{_fmt(c['max_gap'])}. Samples marked unreliable: {len(c['unreliable_samples'])}."
    )
    certs = res.tables.get("certificates")
    if certs is not None and len(certs) and "status" in certs:
        t = certs.groupby("status").size().rename("steps").reset_index()
        doc.table(pd.DataFrame(t))


def _report_sweep(doc: _Doc, res: Results, fig_dir: Path) -> None:
    import pandas as pd

    from ._stats import mean_ci

    entries = res.manifest.get("points", [])
    params = [
        *res.manifest.get("sweep", {}).get("grid", {}),
        *res.manifest.get("sweep", {}).get("zip", {}),
    ]
    doc.h(2, f"Sweep over {', '.join(params)} ({len(entries)} points)")
    doc.table(pd.DataFrame([{"point": e["name"], "status": e.get("status")} for e in entries]))
    rows = []
    for e in entries:
        pt = (res.points or {}).get(e["name"])
        if pt is None:
            continue
        for metric in HEADLINE:
            if "per_sample" in pt and metric in pt["per_sample"]:
                m, lo, hi = mean_ci(pt["per_sample"][metric])
            elif pt.metrics and metric in pt.metrics:
                m, lo, hi = float(pt.metrics[metric]), math.nan, math.nan
            else:
                continue
            rows.append(
                {
                    "point": e["name"],
                    "metric": metric,
                    "mean": m,
                    "ci_low": lo,
                    "ci_high": hi,
                    **{p: _scalar(e["overrides"][p]) for p in params},
                }
            )
    if not rows:
        return
    table = pd.DataFrame(rows)
    doc.h(3, "Headline metrics per point (mean and 95 % CI over samples)")
    doc.table(table[["point", "metric", "mean", "ci_low", "ci_high"]])
    doc.h(3, "Sensitivity")
    for param in params:
        if not pd.api.types.is_numeric_dtype(table[param]):
            continue
        for metric, label in HEADLINE.items():
            t = table[table["metric"] == metric]
            if len(t) < 2:
                continue
            name = f"sens_{param.replace('.', '_')}_{metric}.png"
            doc.fig(
                figure_sensitivity(t, param, metric, label, fig_dir / name),
                f"{label} against {param}",
            )


def _scalar(v: Any) -> Any:
    if isinstance(v, list) and v:
        return float(v[0]) if all(x == v[0] for x in v) else str(v)
    return v


def make_report(folder: str | Path) -> tuple[Path, Path]:
    """Write ``report.md`` (figures in ``figures/``) and ``report.html`` into ``folder``."""
    folder = Path(folder)
    res = load(folder)
    fig_dir = folder / "figures"
    fig_dir.mkdir(exist_ok=True)
    title = f"cdpr-mc report: {res.manifest.get('name') or folder.name}"
    doc = _Doc(folder)
    doc.h(1, title)
    _config_summary(doc, res.manifest)
    if res.kind == "run":
        _report_run(doc, res, fig_dir)
    elif res.kind == "montecarlo":
        _report_mc(doc, res, fig_dir)
    elif res.kind == "sweep":
        _report_sweep(doc, res, fig_dir)
    elif res.kind == "tune":
        from ._tune import report_tune

        report_tune(doc, res, fig_dir)
    md, page = folder / "report.md", folder / "report.html"
    from ._store import _atomic_write

    text_md, text_html = doc.markdown(), doc.html(title)
    _atomic_write(md, lambda tmp: Path(tmp).write_text(text_md))
    _atomic_write(page, lambda tmp: Path(tmp).write_text(text_html))
    return md, page
