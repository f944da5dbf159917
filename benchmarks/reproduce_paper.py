"""The seed paper's section-5 figures next to ours, for each reading of what it leaves open.

Merlet's example (CoGiRo, circle of radius 1 m about (0, 0, 2), dt1 = 5 ms, dt2 = 1 ms,
U = 0.1 s) leaves open the trajectory period and time law, the inner-loop law and gain, and for
case 2 the unit of the l0 error range [-0.01, 0.1], whether the error is a fresh draw or a bias,
and where it enters. This script runs a grid of those readings with `cdpr_jax.simulate` and
prints one Markdown table (paper rows first), optionally also as JSON:

    python benchmarks/reproduce_paper.py [--json PATH] [--seeds 1 2 3]
        [--case2-settings LABEL ...] [--readings UNIT/MODE/LOCATION ...]

(`--case2-settings` and `--readings` rerun some case-2 rows only, without case 1.)

Case 1 (no uncertainty) is about the controller alone: proportional law Kp in {50, 100, 200}
1/s x period {10, 30, 60} s x time law {quintic, constant}, and the "velocity" and
"model_inversion" laws with l0m measured every inner period. The case-1 reading closest to the
paper (smallest mean |log10(ours / paper)| over its four figures) is the setting of case 2:
unit {mm, cm, m} x mode {fresh, bias} x location {feedback, encoder}, min-max over the seeds.
Case 2 is also run at our default setting (P, Kp = 100 1/s, 10 s quintic) for comparison.

For the default and the best case-1 settings, and for the velocity law on a 60 s
constant-speed circle, the errors are also given under other definitions, computed from the
time series: sampled only at the high-level instants k dt1 (where the pose the command aimed
at is the desired pose), the distance to the circle (the path error, blind to a lag along the
path) with the tension deviation from the optimal tensions at the actual pose instead of the
desired one, and the standard definition after the start-up transient (t > 0.5 s).
Runs whose forward kinematics diverged (NaN pose) are counted as lost and left out.
`--render PATH` reprints the table of a saved --json file without simulating.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import cdpr_jax as cj

cj.disable_ynn_fusions()  # before jax is imported: jaxlib reads XLA_FLAGS when it loads

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from cdpr_jax.control.trajectory import Circle  # noqa: E402
from cdpr_jax.uncertainty.models import MeasurementErrorModel  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CENTRE, RADIUS = (0.0, 0.0, 2.0), 1.0
SETTLE = 0.5  # s, start-up transient left out by the "after the transient" definition
K_REAL = (1050.0, 900.0, 950.0, 1020.0, 1010.0, 1000.0, 1040.0, 980.0)
PAPER = {
    1: dict(max_pos=2.275e-5, mean_pos=3.66e-6, max_dT=2.21e-4, mean_dT=1e-4),
    2: dict(
        max_pos=5.75e-3,
        mean_pos=1.04e-3,
        max_dT=0.4844,
        mean_dT=0.28097,
        max_pct=140.13,
        mean_pct=72.85,
    ),
}
FIGURES = ("max_pos", "mean_pos", "max_dT", "mean_dT", "max_pct", "mean_pct", "cc")
METRIC_KEYS = {
    "max_pos": "max_position_error_m",
    "mean_pos": "mean_position_error_m",
    "max_dT": "max_tension_deviation_N",
    "mean_dT": "mean_tension_deviation_N",
    "max_pct": "max_tension_deviation_pct",
    "mean_pct": "mean_tension_deviation_pct",
    "cc": "configuration_changes",
}


@dataclasses.dataclass(frozen=True)
class Setting:
    """A case-1 reading: inner law, gain, measurement instants, trajectory period and law.

    gain: Kp (1/s) of the proportional law, or kp (-) of the velocity law; unused by
    model_inversion.
    """

    law: str = "proportional"
    gain: float = 100.0
    measure_every: str = "outer"
    period: float = 10.0
    time_law: str = "quintic"

    def label(self) -> str:
        ctl = {
            "proportional": f"P Kp={self.gain:g}",
            "velocity": f"velocity kp={self.gain:g}",
            "model_inversion": "model inversion",
        }[self.law]
        return f"{ctl}, l0m {self.measure_every}, {self.period:g} s {self.time_law}"

    def settings(self) -> cj.ControllerSettings:
        return cj.ControllerSettings.build(
            duration=self.period, law=self.law, measure_every=self.measure_every
        )

    def gains(self) -> tuple[float, float]:
        if self.law == "proportional":
            return (self.gain, 1.0)
        return (100.0, self.gain)


DEFAULT = Setting()
# the constant-speed reading whose start-up transient dominates its maximum error
CONSTANT_SPEED = Setting(
    law="velocity", gain=1.0, measure_every="inner", period=60.0, time_law="constant"
)


class Runner:
    """Caches the command schedules (one per trajectory) and times the runs."""

    def __init__(self):
        self.robot = cj.load_robot(ROOT / "configs" / "robots" / "cogiro_paper.yaml")
        self.schedules = {}
        self.trajectories = {}
        self.components = {}
        self.optimal = jax.jit(
            jax.vmap(lambda p, r: cj.optimal_tensions(self.robot, cj.Pose(p, r)).tensions)
        )

    def trajectory(self, s: Setting) -> Circle:
        key = (s.period, s.time_law)
        if key not in self.trajectories:
            self.trajectories[key] = Circle(
                centre=CENTRE, radius=RADIUS, period=s.period, time_law=s.time_law
            )
        return self.trajectories[key]

    def run(self, s: Setting, error_model=None, stiffness=None, seed=1):
        settings = s.settings()
        traj = self.trajectory(s)
        key = (s.period, s.time_law)
        if key not in self.schedules:
            self.schedules[key] = cj.command_schedule(self.robot, traj, settings)
        return cj.simulate(
            self.robot,
            traj,
            settings,
            stiffness=stiffness,
            error_model=error_model,
            key=jax.random.key(seed),
            gains=s.gains(),
            schedule=self.schedules[key],
        )

    def figures(self, res) -> dict:
        fig = {f: float(np.asarray(res.metrics[METRIC_KEYS[f]])) for f in FIGURES}
        fig["not_converged"] = int(np.asarray(res.metrics["not_converged_steps"]))
        return fig

    def other_definitions(self, res, s: Setting) -> dict[str, dict]:
        """The errors of one run under the alternative definitions (see the module doc)."""
        ts = res.timeseries
        m = self.robot.n_cables
        ratio = s.settings().ratio
        p = ts[["x_m", "y_m", "z_m"]].to_numpy()
        pd_ = ts[["x_desired_m", "y_desired_m", "z_desired_m"]].to_numpy()
        tau = ts[[f"tension_{c + 1}_N" for c in range(m)]].to_numpy()
        opt = ts[[f"optimal_tension_{c + 1}_N" for c in range(m)]].to_numpy()
        err = np.linalg.norm(p - pd_, axis=1)
        dev = np.abs(tau - opt)
        pct = 100.0 * dev / opt  # optimal tensions are > 0 on this circle
        hl = (np.arange(len(ts)) + 1) % ratio == 0  # rows at t = k dt1
        settled = ts["t_s"].to_numpy() > SETTLE
        c = np.asarray(CENTRE)
        path = np.hypot(np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) - RADIUS, p[:, 2] - c[2])
        rot = np.asarray(res.outputs.rotation)
        opt_actual = np.asarray(self.optimal(jnp.asarray(p), jnp.asarray(rot)))
        dev_a = np.abs(tau - opt_actual)
        pct_a = 100.0 * dev_a / opt_actual

        def row(e, d, q):
            return dict(
                max_pos=float(e.max()),
                mean_pos=float(e.mean()),
                max_dT=float(d.max()),
                mean_dT=float(d.mean()),
                max_pct=float(q.max()),
                mean_pct=float(q.mean()),
                cc=float(np.asarray(res.metrics["configuration_changes"])),
            )

        d = p - pd_
        radial = np.hypot(pd_[:, 0] - c[0], pd_[:, 1] - c[1])
        u_r = np.stack([(pd_[:, 0] - c[0]) / radial, (pd_[:, 1] - c[1]) / radial], 1)
        e_r = np.abs(np.sum(d[:, :2] * u_r, 1))
        e_t = np.abs(d[:, 0] * -u_r[:, 1] + d[:, 1] * u_r[:, 0])
        e_z = np.abs(d[:, 2])
        self.components[s.label()] = {
            "max_along_path_m": float(e_t.max()),
            "max_radial_m": float(e_r.max()),
            "max_vertical_m": float(e_z.max()),
        }
        print(
            f"# {s.label()}: max |error| along the path {e_t.max():.3g} m, radial"
            f" {e_r.max():.3g} m, vertical {e_z.max():.3g} m",
            file=sys.stderr,
        )
        return {
            "at high-level instants k dt1": row(err[hl], dev[hl], pct[hl]),
            "distance to the path; dT vs optimum at actual pose": row(path, dev_a, pct_a),
            f"after the start-up transient (t > {SETTLE:g} s)": row(
                err[settled], dev[settled], pct[settled]
            ),
        }


def definition_rows(runner: Runner, res, s: Setting) -> list[dict]:
    """Table rows of one case-1 run under the alternative error definitions."""
    return [
        {
            "case": "ours 1",
            "setting": s.label(),
            "definition": name,
            **summarise([fig]),
            "score": score(fig),
        }
        for name, fig in runner.other_definitions(res, s).items()
    ]


def score(fig: dict, case: int = 1) -> float:
    """Mean |log10(ours / paper)| over the paper's figures of a case (0: all equal)."""
    ref = PAPER[case]
    return float(np.mean([abs(math.log10(fig[k] / ref[k])) for k in ref]))


def error_model(unit: str, mode: str, location: str) -> MeasurementErrorModel:
    return MeasurementErrorModel(
        distribution="uniform", low=-0.01, high=0.1, unit=unit, mode=mode, location=location
    )


def case1_grid() -> list[Setting]:
    grid = [
        Setting(gain=kp, period=period, time_law=law)
        for period in (10.0, 30.0, 60.0)
        for law in ("quintic", "constant")
        for kp in (50.0, 100.0, 200.0)
    ]
    inner = dict(measure_every="inner")
    for period in (10.0, 30.0, 60.0):
        grid.append(Setting(law="velocity", gain=1.0, period=period, **inner))
    for kp in (0.0, 2.0):
        grid.append(Setting(law="velocity", gain=kp, period=60.0, **inner))
    grid.append(Setting(law="velocity", gain=1.0, period=60.0, time_law="constant", **inner))
    for period in (10.0, 60.0):
        grid.append(Setting(law="model_inversion", period=period, **inner))
    grid.append(Setting(law="model_inversion", period=60.0, time_law="constant", **inner))
    return grid


def fmt(x: float | None, kind: str) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if kind == "cc":
        return f"{int(x)}"
    if kind in ("max_pct", "mean_pct"):
        return f"{x:.3g}"
    return f"{x:.3g}"


def fmt_range(lo, hi, kind):
    a, b = fmt(lo, kind), fmt(hi, kind)
    return a if a == b else f"{a}-{b}"


def markdown(rows: list[dict]) -> str:
    head = (
        "| case | controller, trajectory | l0 error unit | mode | location | error definition"
        " | max pos. err (m) | mean pos. err (m) | max dT (N) | mean dT (N) | max % | mean %"
        " | CC changes | lost runs | log10 dist. |"
    )
    lines = [head, "|" + "---|" * 15]
    for r in rows:
        cells = [
            r["case"],
            r["setting"],
            r.get("unit", "-"),
            r.get("mode", "-"),
            r.get("location", "-"),
            r.get("definition", "standard"),
        ]
        for f in FIGURES:
            lo, hi = r.get("min", {}).get(f), r.get("max", {}).get(f)
            cells.append(fmt_range(lo, hi, f) if lo is not None else "-")
        cells.append(f"{r['lost']}/{r['n_runs']}" if r.get("n_runs") else "-")
        cells.append(f"{r['score']:.2f}" if r.get("score") is not None else "-")
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines)


def lost(fig: dict) -> bool:
    """A run is lost when its FK diverged (NaN pose from then on); its figures are not used."""
    return math.isnan(fig["max_pos"])


def summarise(figs: list[dict]) -> dict:
    """Min and max of every figure over the runs that were not lost."""
    ok = [d for d in figs if not lost(d)]
    nan = float("nan")
    return {
        "min": {f: min((d[f] for d in ok), default=nan) for f in FIGURES},
        "max": {f: max((d[f] for d in ok), default=nan) for f in FIGURES},
        "lost": len(figs) - len(ok),
        "n_runs": len(figs),
        "runs": figs,
    }


def case2_score(figs: list[dict]) -> float | None:
    ok = [d for d in figs if not lost(d)]
    if not ok:
        return None
    return score({f: float(np.median([d[f] for d in ok])) for f in FIGURES}, 2)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path, help="also write the rows as JSON here")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--case1-only", action="store_true", help="skip case 2")
    ap.add_argument("--render", type=Path, help="only print the table of a saved --json file")
    ap.add_argument(
        "--case2-settings",
        nargs="+",
        metavar="LABEL",
        help="only case 2, at these settings (labels as in the table, e.g. 'velocity kp=2, l0m "
        "inner, 60 s quintic'); case 1 is not run",
    )
    ap.add_argument(
        "--readings",
        nargs="+",
        metavar="UNIT/MODE/LOCATION",
        help="only these case-2 readings, e.g. cm/fresh/encoder (default: all 12)",
    )
    args = ap.parse_args(argv)
    readings = [
        (unit, mode, location)
        for unit in ("mm", "cm", "m")
        for mode in ("fresh", "bias")
        for location in ("feedback", "encoder")
    ]
    if args.readings:
        asked = [tuple(r.split("/")) for r in args.readings]
        unknown = [r for r, a in zip(args.readings, asked, strict=True) if a not in readings]
        if unknown:
            ap.error(
                f"--readings: unknown {unknown}; UNIT in mm cm m, MODE fresh bias, "
                "LOCATION feedback encoder"
            )
        readings = [r for r in readings if r in asked]
    case2_settings = None
    if args.case2_settings:
        known = {x.label(): x for x in [DEFAULT, *case1_grid()]}
        unknown = [label for label in args.case2_settings if label not in known]
        if unknown:
            ap.error(f"--case2-settings: unknown {unknown}; known: {sorted(known)}")
        case2_settings = [known[label] for label in args.case2_settings]
    if args.render:
        saved = json.loads(args.render.read_text())
        rows = []
        for r in saved["rows"]:
            if "runs" in r:
                r = {**r, **summarise(r["runs"])}
                if r["case"] == "ours 2":
                    r["score"] = case2_score(r["runs"])
            rows.append(r)
        print(markdown(rows))
        return 0
    t_start = time.perf_counter()
    runner = Runner()
    rows: list[dict] = []

    def paper_row(case):
        ref = PAPER[case]
        vals = {f: ref.get(f) for f in FIGURES}
        return {
            "case": f"paper {case}",
            "setting": "not stated",
            "unit": "-" if case == 1 else "?",
            "mode": "-" if case == 1 else "?",
            "location": "-" if case == 1 else "?",
            "min": vals,
            "max": vals,
            "score": None,
        }

    # ---- case 1: the controller alone
    case1 = []
    for s in case1_grid() if case2_settings is None else []:
        t = time.perf_counter()
        res = runner.run(s)
        fig = runner.figures(res)
        row = {"case": "ours 1", "setting": s.label(), **summarise([fig]), "score": score(fig)}
        row["_setting"] = s
        row["_result"] = res
        case1.append(row)
        print(f"# {s.label()}: {time.perf_counter() - t:.1f} s", file=sys.stderr)
    if case1:
        rows.append(paper_row(1))
        best = min(case1, key=lambda r: r["score"])
        best_setting = best["_setting"]
        for row in case1:
            rows.append(row)
        for s in dict.fromkeys([DEFAULT, best_setting, CONSTANT_SPEED]):
            res = next(r["_result"] for r in case1 if r["_setting"] == s)
            rows.extend(definition_rows(runner, res, s))
        case2_settings = [best_setting, DEFAULT]

    # ---- case 2: uncertainties, at the best case-1 setting and at our default
    if not args.case1_only:
        rows.append(paper_row(2))
        for s in dict.fromkeys(case2_settings):
            for unit, mode, location in readings:
                t = time.perf_counter()
                model = error_model(unit, mode, location)
                figs = [runner.figures(runner.run(s, model, K_REAL, seed)) for seed in args.seeds]
                summ = summarise(figs)
                rows.append(
                    {
                        "case": "ours 2",
                        "setting": s.label(),
                        "unit": unit,
                        "mode": mode,
                        "location": location,
                        **summ,
                        "score": case2_score(figs),
                    }
                )
                print(
                    f"# case 2 {s.label()} {unit} {mode} {location}:"
                    f" {time.perf_counter() - t:.1f} s",
                    file=sys.stderr,
                )

    elapsed = time.perf_counter() - t_start
    table = markdown(rows)
    print(table)
    best_text = (
        f"Best case-1 reading: {best_setting.label()} (log10 dist. {best['score']:.2f}). "
        if case1
        else "Case 1 not run (--case2-settings). "
    )
    print(
        f"\n{best_text}"
        f"Seeds {args.seeds}; case-2 cells are min-max over them, log10 dist. of the median. "
        f"Run time {elapsed:.0f} s."
    )
    if args.json:
        clean = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
        payload = {
            "rows": clean,
            "best_case1_setting": dataclasses.asdict(best_setting) if case1 else None,
            "seeds": args.seeds,
            "case1_error_components": runner.components,
            "run_time_s": elapsed,
            "jax": jax.__version__,
        }
        args.json.write_text(json.dumps(payload, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
