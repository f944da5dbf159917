"""Reports of a result folder: ``report.md`` (figures as PNG files beside it) and a
self-contained ``report.html`` (figures embedded as base64 PNG).

A report is a list of blocks (headings, paragraphs, tables, figures) rendered twice. Statistics
are computed here from ``per_sample`` (means with normal 95 % intervals, slack probabilities
with exact Clopper-Pearson intervals), so a report does not depend on the layout of
``summary.parquet``.
"""

from __future__ import annotations

import base64
import functools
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
from ._stats import describe, mean_ci, proportion_ci
from ._store import Results, load

__all__ = ["make_report"]


@functools.cache
def _headline() -> dict[str, str]:
    """{column: label} of the headline metrics, in the engine's list order: the columns marked
    `headline` in `cdpr_jax.engine.metrics.METRICS` (imported on first use: importing
    experiments does not import JAX)."""
    from cdpr_jax.engine.metrics import headline_columns

    return {c.name: c.label for c in headline_columns()}


def __getattr__(name: str):
    if name == "HEADLINE":
        return _headline()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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

    def details(self, title: str, note: str = ""):
        """Start a section collapsed in the HTML page (a heading in the Markdown)."""
        self.blocks.append(("details", title, note))

    def end_details(self):
        self.blocks.append(("end_details",))

    def markdown(self) -> str:
        out = []
        for b in self.blocks:
            if b[0] == "h":
                out.append("#" * b[1] + " " + b[2])
            elif b[0] == "p":
                out.append(b[1])
            elif b[0] == "details":
                out.append(f"## {b[1]}" + (f"\n\n{b[2]}" if b[2] else ""))
            elif b[0] == "end_details":
                continue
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
            " #ccc;padding:2px 6px;text-align:right}img{max-width:100%}"
            "summary{cursor:pointer;margin:1em 0}</style></head><body>",
        ]
        for b in self.blocks:
            if b[0] == "h":
                out.append(f"<h{b[1]}>{html.escape(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                out.append(f"<p>{html.escape(b[1])}</p>")
            elif b[0] == "details":
                note = f" <small>{html.escape(b[2])}</small>" if b[2] else ""
                out.append(
                    f"<details><summary><h2 style='display:inline'>{html.escape(b[1])}</h2>"
                    f"{note}</summary>"
                )
            elif b[0] == "end_details":
                out.append("</details>")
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
    """The configuration, last and collapsed: the finding comes first."""
    import pandas as pd

    cfg = manifest.get("config", {})
    rows = [{"field": "seed", "value": str(cfg["seed"])}] if "seed" in cfg else []
    # every block that decides a result (the flag thresholds decide every flag count);
    # `outputs` and `clusters` say only where and how it ran
    for block in (
        "robot",
        "trajectory",
        "controller",
        "uncertainty",
        "montecarlo",
        "flags",
        "certification",
        "sweep",
        "tune",
    ):
        value = cfg.get(block)
        if not isinstance(value, dict):
            continue
        for k, v in _flatten(value, block):
            if k.endswith(("exit_points", "platform_points")):
                continue
            rows.append({"field": k, "value": str(v)})
    doc.details("Configuration", f"({len(rows)} fields; click to open)")
    doc.p(
        f"Source: {manifest.get('source')}; created {manifest.get('created')}; versions: "
        + ", ".join(f"{k} {v}" for k, v in manifest.get("versions", {}).items())
    )
    doc.table(pd.DataFrame(rows))
    doc.end_details()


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
        p, lo, hi = proportion_ci(k, n)
        rows.append({"cable": i, "slack_samples": k, "probability": p, "ci_low": lo, "ci_high": hi})
        i += 1
    return pd.DataFrame(rows)


def _report_run(doc: _Doc, res: Results, fig_dir: Path) -> None:
    import pandas as pd

    m = res.metrics or {}
    doc.h(2, "Finding (single run)")
    nominal = _read_optional_json(Path(res.path) / "metrics_nominal.json")
    rows = []
    for k in _headline():
        if k in m:
            row = {"metric": _headline()[k], "with uncertainty": m[k]}
            if nominal and k in nominal:
                row["without uncertainty"] = nominal[k]
            rows.append(row)
    if "slack_fraction" in m:
        rows.append(
            {
                "metric": "slack fraction per cable",
                "with uncertainty": ", ".join(f"{x:.3g}" for x in m["slack_fraction"]),
            }
        )
    doc.table(pd.DataFrame(rows))
    ts = res.tables.get("timeseries")
    if ts is not None:
        doc.h(2, "Figures")
        p1 = figure_position_error(
            ts, res.tables.get("timeseries_nominal"), fig_dir / "report_fig1_position_error.png"
        )
        doc.fig(p1, "Positioning error over time, with uncertainty and nominal (paper Fig. 1)")
        p2 = figure_tension(ts, fig_dir / "report_fig2_cable1_tension.png")
        span = _first_seconds(ts["t_s"])
        doc.fig(p2, f"Cable 1 tension and its optimal over {span} (paper Fig. 2)")


def _first_seconds(t, shown: float = 3.0) -> str:
    """What the tension figures show of a run with times ``t`` (s): its first ``shown`` s,
    or the whole of a shorter one."""
    import numpy as np  # deferred, as elsewhere in this module

    end = float(np.nanmax(np.asarray(t, dtype=float))) if len(t) else 0.0
    return f"the first {shown:g} s" if end > shown else f"the whole run ({end:g} s)"


def _read_optional_json(path: Path):
    import json

    return json.loads(path.read_text()) if path.is_file() else None


def _certified_sentence(c: dict[str, Any] | None, fc: dict[str, Any] | None) -> str:
    if c is None:
        flagged = (fc or {}).get("flagged_steps")
        head = f"{flagged} steps were flagged; " if flagged is not None else ""
        return head + "their certification was not run (`cdpr-mc certify DIR`)."
    if not c.get("flagged_steps"):
        return "No step was flagged, so there was nothing to certify."
    lo, hi = c["refuted_fraction_ci95"]
    every = " (every one" + (
        f" but the {c['records_lost']} of samples lost before the step)"
        if c.get("records_lost")
        else ")"
    )
    return (
        f"Of {c['flagged_steps']} flagged steps, {c['verified']} were verified"
        + (" (a random subset)" if c["subset"] else "")
        + (every if c.get("all_verified") else "")
        + f": {c['certified']} certified, {c['refuted']} refuted, {c['undecided']} undecided "
        f"(refuted fraction {_fmt(c['refuted_fraction'])}, 95 % CI [{_fmt(lo)}, {_fmt(hi)}])."
    )


def alive_table(bands, signal: str = "position_error_m", rows: int = 10):
    """Samples alive (a finite value of ``signal``) over time: about ``rows`` instants and
    the instant with the fewest; None when the bands have no ``n_alive`` column."""
    import numpy as np
    import pandas as pd

    if bands is None or "n_alive" not in bands:
        return None
    b = bands[bands["signal"] == signal].sort_values("t_s")
    if not len(b):
        return None
    idx = set(np.linspace(0, len(b) - 1, min(rows, len(b))).round().astype(int).tolist())
    idx.add(int(np.argmin(b["n_alive"].to_numpy())))
    t = b.iloc[sorted(idx)]
    return pd.DataFrame({"t_s": t["t_s"].to_numpy(), "samples alive": t["n_alive"].to_numpy()})


def _report_mc(doc: _Doc, res: Results, fig_dir: Path, prefix: str = "") -> None:
    import pandas as pd

    from ._run import describe_lost, lost_mask, lost_samples

    ps_all = res["per_sample"]
    n = len(ps_all)
    lost = lost_samples(ps_all)
    ps = ps_all[~lost_mask(ps_all)]
    cols = [c for c in _headline() if c in ps]
    fc = res.manifest.get("flag_counts")
    # ---- the finding first
    doc.h(2, "Finding")
    if lost["lost"]:
        alive = (
            f"{describe_lost(lost)}: a lost sample found no equilibrium of the platform; the "
            f"statistics below are over the {lost['alive']} samples not lost."
        )
    else:
        alive = f"{n} samples, none lost."
    doc.p(f"{alive} {_certified_sentence(res.certification, fc)}")
    nom = _read_optional_json(Path(res.path) / "nominal_metrics.json")
    rows = []
    for c in cols:
        mean, lo, hi = mean_ci(ps[c])
        row = {"metric": _headline()[c]}
        if nom is not None and c in nom:
            row["without uncertainty"] = nom[c]
        row["with uncertainty: mean"] = mean
        row["95 % CI"] = f"[{lo:.4g}, {hi:.4g}]"
        if nom is not None and c in nom:
            row["ratio"] = mean / nom[c] if nom[c] else float("nan")
        row["samples"] = int(ps[c].notna().sum())
        rows.append(row)
    if nom is not None:
        doc.p(
            "The same trajectory and controller without uncertainty (real stiffness = assumed, "
            "no measurement error) next to the Monte-Carlo mean over the samples, with its "
            "95 % normal confidence interval (SI units)."
        )
    else:
        doc.p("Mean over the samples with its 95 % normal confidence interval (SI units).")
    doc.table(pd.DataFrame(rows))
    _without_doubtful(doc, ps, cols)
    _rating(doc, ps, res.manifest.get("cable_rating"))
    # ---- the figures
    doc.h(2, "Figures")
    bands = res.tables.get("bands")
    if bands is not None and len(bands):
        alive_note = (
            ", and below it the samples alive at each instant (the bands are over those)"
            if "n_alive" in bands
            else ""
        )
        doc.fig(
            figure_error_bands(
                bands, fig_dir / f"{prefix}error_bands.png", n, res.tables.get("nominal")
            ),
            "Positioning error over time: median, 5-95 % band and 99 % quantile, and the run "
            "without uncertainty" + alive_note,
        )
        doc.fig(
            figure_tension_bands(
                bands,
                res.tables.get("optimal"),
                fig_dir / f"{prefix}tension_bands.png",
                nominal=res.tables.get("nominal"),
            ),
            f"Cable 1 tension bands and its optimal tension over {_first_seconds(bands['t_s'])}",
        )
    slack = slack_table(ps)
    if len(slack):
        doc.fig(
            figure_slack(slack, fig_dir / f"{prefix}slack.png"),
            "Probability that each cable goes slack at least once",
        )
    doc.fig(figure_maxima(ps, fig_dir / f"{prefix}maxima.png"), "Per-sample maxima")
    # ---- the tables
    doc.h(2, f"Statistics ({len(ps)} samples not lost, of {n})")
    doc.p("Mean with its 95 % normal confidence interval, and quantiles over the samples (SI).")
    doc.table(describe(ps, cols))
    if len(slack):
        doc.h(3, "Slack probability per cable (exact 95 % Clopper-Pearson intervals)")
        doc.table(slack)
    alive_t = alive_table(bands)
    if alive_t is not None:
        doc.h(3, "Samples alive over time")
        doc.p(
            "The band statistics at each instant are over the samples with a finite value "
            "there (a lost sample has none after it is lost)."
        )
        doc.table(alive_t)
    if lost["lost"]:
        doc.h(3, "Lost samples")
        doc.table(pd.DataFrame([{"reason": r, "samples": k} for r, k in lost["reasons"].items()]))
    if fc:
        doc.h(3, "Flagged steps")
        doc.table(pd.DataFrame([{"count": k, "value": v} for k, v in fc.items()]))
        dropped = int(fc.get("records_dropped", 0))
        if dropped:
            cap = res.manifest.get("config", {}).get("montecarlo", {}).get("record_capacity")
            doc.p(
                f"{dropped} flagged steps were counted but not recorded: the records are "
                f"capped at record_capacity = {cap} in all, and at {_chunk_records()} per "
                "device and time chunk (see docs/experiments.md)."
            )
    _certification(doc, res)


def _rating(doc: _Doc, ps, rating: dict[str, Any] | None) -> None:
    """The largest tensions against the cables' rating (the robot's `tension_max`, recorded
    in the manifest), where the robot has one: how many samples exceed it, and by how much."""
    import numpy as np

    top = (rating or {}).get("tension_max_N")
    cols = [f"max_tension_{i + 1}_N" for i in range(len(top or []))]
    if not top or all(t is None for t in top) or not all(c in ps for c in cols) or not len(ps):
        return
    limit = np.array([np.inf if t is None else t for t in top])
    peak = ps[cols].to_numpy(dtype=float)  # samples x cables
    if not np.isfinite(peak).any():
        return
    over = peak > limit
    worst = np.unravel_index(np.nanargmax(peak / limit), peak.shape)
    cable, value, rated = worst[1] + 1, peak[worst], limit[worst[1]]
    if over.any():
        per_cable = ", ".join(
            f"cable {i + 1}: {int(over[:, i].sum())}" for i in range(len(top)) if over[:, i].any()
        )
        doc.p(
            f"**Cable rating exceeded** in {int(over.any(axis=1).sum())} of {len(ps)} samples "
            f"({per_cable}); the largest load against its rating: {_fmt(value)} N on cable "
            f"{cable}, rated {_fmt(rated)} N (the robot's `tension_max`)."
        )
    else:
        doc.p(
            f"No sample exceeds its cables' rating (the robot's `tension_max`): the largest "
            f"load against its rating is {_fmt(value)} N on cable {cable}, rated {_fmt(rated)} N."
        )


def _without_doubtful(doc: _Doc, ps, cols) -> None:
    """The headline figures over every sample and over the samples without a refuted or
    undecided step (`doubtful` in per_sample, written by the certification)."""
    import pandas as pd

    if "doubtful" not in ps or not len(ps):
        return
    bad = ps["doubtful"].to_numpy(dtype=bool)
    if not bad.any():  # the table would repeat the headline's figures
        if "flagged_steps" not in ps or ps["flagged_steps"].sum() > 0:
            doc.p("Every flagged step was certified: the figures above stand as they are.")
        return
    unrel = int(ps["unreliable"].sum()) if "unreliable" in ps else 0
    clean = ps[~bad]
    doc.p(
        f"{int(bad.sum())} of {len(ps)} samples have a flagged step that was not certified "
        f"({unrel} with a refuted step, the others undecided). The same figures without them "
        "(a sample whose float result may be wrong at some step is left out):"
    )
    rows = []
    for c in cols:
        mean, lo, hi = mean_ci(ps[c])
        row = {
            "metric": _headline()[c],
            "all samples: mean": mean,
            "95 % CI": f"[{lo:.4g}, {hi:.4g}]",
        }
        if len(clean):
            m2, lo2, hi2 = mean_ci(clean[c])
            row["without them: mean"] = m2
            row["95 % CI "] = f"[{lo2:.4g}, {hi2:.4g}]"
        row["samples (all / without)"] = (
            f"{int(ps[c].notna().sum())} / {int(clean[c].notna().sum())}"
        )
        rows.append(row)
    doc.table(pd.DataFrame(rows))


def _chunk_records() -> int:
    """The engine's cap on the flagged steps recorded per device and time chunk."""
    try:
        from cdpr_jax.engine.montecarlo import CHUNK_RECORDS
    except ImportError:
        return 256
    return int(CHUNK_RECORDS)


def _certification(doc: _Doc, res: Results) -> None:
    import pandas as pd

    doc.h(3, "Certification")
    c = res.certification
    if c is None:
        doc.p("Not run (enable `certification` in the config, or run `cdpr-mc certify DIR`).")
        return
    if not c.get("flagged_steps"):
        doc.p(
            "No step was flagged (the flag thresholds are in the configuration), so there "
            "was nothing to certify."
        )
        return
    lo, hi = c["refuted_fraction_ci95"]
    if c.get("mode") == "stream":
        doc.p(
            "Every flagged step was handed to the certification as the simulation computed "
            "it (the fast interval pass, the ball-arithmetic path for what it left; "
            f"{c.get('n_jobs')} worker process(es), {_fmt(c.get('seconds'))} s beside a "
            f"simulation of {_fmt(c.get('simulation_seconds'))} s). records.jsonl keeps the "
            f"refuted and undecided steps and a random sample of "
            f"{c.get('records_kept_certified_sample', 0)} certified ones."
        )
    doc.p(
        f"{c['flagged_steps']} steps flagged, {c['records_kept']} records kept "
        f"({c['records_dropped']} dropped)"
        + (
            f", {c['records_lost']} flagged steps of samples already lost before them (nothing "
            "to verify)"
            if c.get("records_lost")
            else ""
        )
        + f", {c['verified']} verified"
        + (" (a random subset drawn with the config seed)" if c["subset"] else "")
        + f": {c['certified']} certified, {c['refuted']} refuted, {c['undecided']} undecided. "
        f"Refuted fraction {_fmt(c['refuted_fraction'])} (95 % CI [{_fmt(lo)}, {_fmt(hi)}]). "
        f"Largest gap between the float result and the certified enclosure: "
        f"{_fmt(c['max_gap'])}. Samples marked unreliable: {len(c['unreliable_samples'])}."
    )
    if "by_method" in c or "jump_proofs" in c:
        by, jumps = c.get("by_method", {}), c.get("jump_proofs", {})
        doc.p(
            f"The final status (certified, refuted or undecided) came from the fast interval "
            f"pass for {by.get('fast', 0)} steps, the ball-arithmetic path for {by.get('arb', 0)}, "
            f"the input check for {by.get('input', 0)}. Jumps of the "
            f"rest lengths followed through their located configuration changes: "
            f"{jumps.get('events', 0)}, proven by monotonicity without locating them: "
            f"{jumps.get('monotonicity', 0)} (docs/certify.md)."
        )
    if "by_flag" in c:
        doc.p(
            "Per flag kind (a step counts under every flag it carries); samples with a "
            f"refuted step: {c.get('samples_with_refuted', 0)}, with an undecided step: "
            f"{c.get('samples_with_undecided', 0)}."
        )
        # counts as text: the table's number format keeps 4 significant digits
        rows = [{"flag": k, **{s: str(n) for s, n in v.items()}} for k, v in c["by_flag"].items()]
        doc.table(pd.DataFrame(rows))
    certs = res.tables.get("certificates")
    if certs is not None and len(certs) and "status" in certs:
        t = certs.groupby("status").size().rename("steps").reset_index()
        doc.table(pd.DataFrame(t))


def _report_sweep(doc: _Doc, res: Results, fig_dir: Path) -> None:
    import pandas as pd

    from ._run import lost_mask
    from ._stats import mean_ci

    entries = res.manifest.get("points", [])
    params = [
        *res.manifest.get("sweep", {}).get("grid", {}),
        *res.manifest.get("sweep", {}).get("zip", {}),
    ]
    rows, alive = [], []
    for e in entries:
        pt = (res.points or {}).get(e["name"])
        if pt is None:
            continue
        ps = None
        if "per_sample" in pt:
            ps_all = pt["per_sample"]
            ps = ps_all[~lost_mask(ps_all)]
            alive.append(
                {"point": e["name"], "samples": len(ps_all), "lost": len(ps_all) - len(ps)}
            )
        for metric in _headline():
            if ps is not None and metric in ps:
                m, lo, hi = mean_ci(ps[metric])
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
    done = sum(1 for e in entries if e.get("status") == "complete")
    doc.h(2, "Finding")
    lost_total = sum(a["lost"] for a in alive)
    doc.p(
        f"A sweep over {', '.join(params)}: {len(entries)} points, {done} complete. "
        + (
            f"{lost_total} samples lost over all points (left out of the statistics, see "
            "the table of points)."
            if lost_total
            else "No sample was lost."
        )
    )
    table = pd.DataFrame(rows)
    if rows:
        doc.p("Headline metrics per point: mean and 95 % CI over the samples not lost (SI).")
        doc.table(table[["point", "metric", "mean", "ci_low", "ci_high"]])
        doc.h(2, "Figures: sensitivity")
        for param in params:
            if not pd.api.types.is_numeric_dtype(table[param]):
                continue
            for metric, label in _headline().items():
                t = table[table["metric"] == metric]
                if len(t) < 2:
                    continue
                name = f"sens_{param.replace('.', '_')}_{metric}.png"
                doc.fig(
                    figure_sensitivity(t, param, metric, label, fig_dir / name),
                    f"{label} against {param}",
                )
    doc.h(2, "Points")
    status = pd.DataFrame([{"point": e["name"], "status": e.get("status")} for e in entries])
    if alive:
        status = status.merge(pd.DataFrame(alive), on="point", how="left")
    doc.table(status)


def _scalar(v: Any) -> Any:
    if isinstance(v, list) and v:
        return float(v[0]) if all(x == v[0] for x in v) else str(v)
    return v


def make_report(folder: str | Path, *, echo=None) -> tuple[Path, Path]:
    """Write ``report.md`` (figures in ``figures/``) and ``report.html`` into a complete
    result folder or sweep root of this tool, as one step (the folder is locked, and left as
    it was if anything fails). The report opens with the finding (headline figures with
    their intervals, lost samples, certified steps), then the figures, the tables, and the
    configuration (collapsed in the HTML page).

    Raises:
        FolderError: not a complete result of this tool. LockedError: another process
            writes into it.
    """
    from ._lock import folder_lock
    from ._run import _check_result
    from ._store import update_folder

    folder = Path(folder)
    _check_result(folder, "report", kinds=("run", "montecarlo", "sweep", "tune"))
    with folder_lock(folder, "the result folder", echo=echo):
        update_folder(folder, lambda tmp: _write_report(tmp, folder.name), echo=echo)
    return folder / "report.md", folder / "report.html"


def _write_report(folder: Path, name: str) -> None:
    """The report of ``folder`` (a copy of the result folder ``name``) written into it."""
    from ._store import _atomic_write

    res = load(folder, warn_incomplete=False)  # the working copy: its marker comes last
    fig_dir = folder / "figures"
    fig_dir.mkdir(exist_ok=True)
    title = f"cdpr-mc report: {res.manifest.get('name') or name}"
    doc = _Doc(folder)
    doc.h(1, title)
    if res.kind == "run":
        _report_run(doc, res, fig_dir)
    elif res.kind == "montecarlo":
        _report_mc(doc, res, fig_dir)
    elif res.kind == "sweep":
        _report_sweep(doc, res, fig_dir)
    elif res.kind == "tune":
        from ._tune import report_tune

        report_tune(doc, res, fig_dir)
    _config_summary(doc, res.manifest)
    text_md, text_html = doc.markdown(), doc.html(title)
    _atomic_write(folder / "report.md", lambda tmp: Path(tmp).write_text(text_md))
    _atomic_write(folder / "report.html", lambda tmp: Path(tmp).write_text(text_html))
    if not any(fig_dir.iterdir()):
        fig_dir.rmdir()  # no figures (a sweep of points without tables): no empty folder
