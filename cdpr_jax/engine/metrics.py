"""Per-run metrics as objects, accumulated on the fly so that the Monte-Carlo engine never
stores a trajectory: the same metrics serve `simulate`, `run_montecarlo` and the NumPy
baseline.

A metric is one small class (a `Metric`) with three methods:

- `init(n_samples, m)`: its zero accumulator (a pytree of arrays with a leading sample axis);
- `update(acc, out)`: fold one period's `StepOutput` (leading sample axis) into it; traced by
  JAX in the engine, and run on NumPy arrays by the NumPy baseline (`array_namespace(out)`
  gives the module to call, `jax.numpy` or `numpy`);
- `finalize(acc, duration)`: on the host, NumPy: the named results (one array per `Column`).

and its `columns`: the name, unit and report label of each result. The engine combines the
metrics of a list (`METRICS`, the default) into one accumulator, a dict {metric name: its
accumulator} (`init_all`, `update_all`, `finalize_all`); `per_sample_columns` lays the results
out as per_sample's columns (a per-cable result as one column per cable). A new metric is one
class, given to `simulate` / `run_montecarlo` in the list (`metrics=(*METRICS, New())`) or added
to `METRICS`; the report's headline tables are the columns marked `headline` (`headline_columns`).

Definitions of the default metrics (over the end states of all inner periods, t = dt2 ..
duration):

- max/mean_position_error_m: |p(t) - p_d(t)|, desired position p_d of the trajectory.
- max/mean_orientation_error_rad: rotation angle of R_d(t)^T R(t).
- max/mean_tension_deviation_N: |tau_i(t) - tau*_i(t)| over every cable and period, tau* the
  optimal (minimum-norm, bounded) tensions at the desired pose at t; per cable
  max_tension_deviation_per_cable_N (per_sample: max_tension_deviation_<i>_N).
- max/mean_tension_deviation_pct: the same relative to tau*_i(t), in % (cables with tau* = 0
  are left out).
- max_tension_N: the largest tension over every cable and period; per cable
  max_tension_per_cable_N (per_sample: max_tension_<i>_N), to compare with the cables'
  rating (the robot's `tension_max`; the report does).
- slack_fraction (per cable, per_sample: slack_fraction_<i>): fraction of the duration the
  cable is slack (event times inside periods included).
- configuration_changes: number of cable-configuration changes (each cable's change counts;
  at most one per cable and inner period, the first, is counted and located), counted from
  the start state at t = 0, whose rest lengths already hold the first measurement's error
  (so a cable may be slack at t = 0: samples of the shipped case-2 reading do start so);
  per cable configuration_changes_per_cable (per_sample: configuration_changes_<i>).
- not_converged_steps, flagged_steps: periods whose FK missed its tolerance / were flagged.
- lost_steps: periods whose pose is not finite: the FK found no equilibrium on the platform's
  branch from the previous pose (see `SolverOptions.branch_radius`), after which the run
  is lost and its maxima are NaN. A lost sample is reported, never averaged in silently:
  lost (bool), lost_at_s (end of the period where it was lost, nan: never), loss_reason
  (a code; per_sample: "no_equilibrium", "fold", "" when not lost) and loss_distance_m
  (distance from the last pose of the nearest equilibrium found, nan: none found).
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Iterable
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cdpr_jax.engine.step import LOSS_REASONS

__all__ = [
    "Column",
    "Metric",
    "MaxAndMean",
    "TensionDeviation",
    "TensionDeviationPct",
    "MaxTension",
    "SlackFraction",
    "ConfigurationChanges",
    "SolverSteps",
    "Loss",
    "METRICS",
    "array_namespace",
    "check_metrics",
    "init_all",
    "update_all",
    "finalize_all",
    "per_sample_columns",
    "headline_columns",
]


class Column(NamedTuple):
    """One named result of a metric.

    name: its key in `finalize`'s dict and `simulate`'s metrics, and for a per-sample scalar
        its per_sample column. unit: SI unit ("" for a count, a fraction or a flag).
    label: its name in the report's tables. headline: shown in the report's headline tables
        (and a sweep point's summary).
    cables: for a per-cable result ((samples, m) array), the per_sample column of cable i
        (1-based) as a format string with `{i}`; None: one value per sample.
    codes: for a coded result, the text per_sample holds for each code (a code not listed:
        ""); None: the value itself.
    """

    name: str
    unit: str
    label: str
    headline: bool = False
    cables: str | None = None
    codes: dict | None = None


def array_namespace(out) -> Any:
    """The array module of a step output: `jax.numpy` (traced in the engine) or `numpy` (the
    NumPy baseline)."""
    return out.position_error.__array_namespace__()


@dataclasses.dataclass(frozen=True)
class Metric(abc.ABC):
    """One per-run metric (see the module docstring). A subclass sets `name` (unique in a
    list: its key in the accumulator) and `columns`, and writes the three methods. Options of
    a metric are dataclass fields (a frozen dataclass: a metric is part of the compiled
    program's static arguments, so it must be hashable)."""

    name: ClassVar[str]
    columns: ClassVar[tuple[Column, ...]]

    @abc.abstractmethod
    def init(self, n_samples: int, m: int) -> Any:
        """The zero accumulator of `n_samples` samples of a robot with `m` cables."""

    @abc.abstractmethod
    def update(self, acc: Any, out) -> Any:
        """`acc` with one period's `StepOutput` (leading sample axis) folded in."""

    @abc.abstractmethod
    def finalize(self, acc: Any, duration: float) -> dict[str, np.ndarray]:
        """The results {column name: (samples,) or (samples, m) array}, NumPy, SI units."""


def _zeros(n_samples: int, m: int | None = None, dtype=jnp.float64):
    return jnp.zeros((n_samples,) if m is None else (n_samples, m), dtype)


@dataclasses.dataclass(frozen=True)
class MaxAndMean(Metric):
    """The maximum and the mean over the periods of a per-sample signal of the step output:
    columns max_<signal>_<unit> and mean_<signal>_<unit>."""

    signal: str
    unit: str
    headline: bool = False

    @property
    def name(self) -> str:
        return self.signal

    @property
    def columns(self) -> tuple[Column, ...]:
        text = self.signal.replace("_", " ")
        return tuple(
            Column(
                f"{kind}_{self.signal}_{self.unit}",
                self.unit,
                f"{kind} {text} ({self.unit})",
                self.headline,
            )
            for kind in ("max", "mean")
        )

    def init(self, n_samples, m):
        return {
            "max": _zeros(n_samples),
            "sum": _zeros(n_samples),
            "steps": _zeros(n_samples, dtype=jnp.int64),
        }

    def update(self, acc, out):
        xp, x = array_namespace(out), getattr(out, self.signal)
        return {"max": xp.maximum(acc["max"], x), "sum": acc["sum"] + x, "steps": acc["steps"] + 1}

    def finalize(self, acc, duration):
        max_, mean = self.columns
        return {max_.name: acc["max"], mean.name: acc["sum"] / acc["steps"].astype(float)}


class TensionDeviation(Metric):
    """|tau - tau*| (N): the maximum over the cables and periods, the mean over them, and the
    maximum over the periods of each cable."""

    name = "tension_deviation"
    columns = (
        Column("max_tension_deviation_N", "N", "max tension deviation (N)", headline=True),
        Column("mean_tension_deviation_N", "N", "mean tension deviation (N)", headline=True),
        Column(
            "max_tension_deviation_per_cable_N",
            "N",
            "max tension deviation per cable (N)",
            cables="max_tension_deviation_{i}_N",
        ),
    )

    def init(self, n_samples, m):
        return {
            "max": _zeros(n_samples, m),
            "sum": _zeros(n_samples),
            "steps": _zeros(n_samples, dtype=jnp.int64),
        }

    def update(self, acc, out):
        xp, dev = array_namespace(out), out.tension_deviation
        return {
            "max": xp.maximum(acc["max"], dev),
            "sum": acc["sum"] + xp.sum(dev, axis=-1),
            "steps": acc["steps"] + 1,
        }

    def finalize(self, acc, duration):
        m = acc["max"].shape[-1]
        return {
            "max_tension_deviation_N": np.max(acc["max"], axis=-1),
            "mean_tension_deviation_N": acc["sum"] / (acc["steps"].astype(float) * m),
            "max_tension_deviation_per_cable_N": acc["max"],
        }


class TensionDeviationPct(Metric):
    """|tau - tau*| / tau* (%): the maximum and the mean over the cables with tau* > 0 and the
    periods (a lost sample's NaN tensions make its figures NaN)."""

    name = "tension_deviation_pct"
    columns = (
        Column("max_tension_deviation_pct", "%", "max tension deviation (%)", headline=True),
        Column("mean_tension_deviation_pct", "%", "mean tension deviation (%)", headline=True),
    )

    def init(self, n_samples, m):
        return {
            "max": _zeros(n_samples),
            "sum": _zeros(n_samples),
            "count": _zeros(n_samples, dtype=jnp.int64),
        }

    def update(self, acc, out):
        xp, pct = array_namespace(out), out.tension_deviation_pct
        valid = ~xp.isnan(pct)
        # cables with tau* = 0 are left out; a lost sample (NaN tensions) makes its figures NaN
        pct0 = xp.where(xp.isnan(out.tension_deviation), xp.nan, xp.where(valid, pct, 0.0))
        return {
            "max": xp.maximum(acc["max"], xp.max(pct0, axis=-1)),
            "sum": acc["sum"] + xp.sum(pct0, axis=-1),
            "count": acc["count"] + xp.sum(valid, axis=-1),
        }

    def finalize(self, acc, duration):
        return {
            "max_tension_deviation_pct": acc["max"],
            "mean_tension_deviation_pct": acc["sum"] / np.maximum(acc["count"], 1),
        }


class MaxTension(Metric):
    """The largest tension (N) over the periods, of each cable and of all: what a cable's
    rating (the robot's `tension_max`) is compared with (a lost sample's are NaN)."""

    name = "max_tension"
    columns = (
        Column("max_tension_N", "N", "max tension (N)"),
        Column(
            "max_tension_per_cable_N", "N", "max tension per cable (N)", cables="max_tension_{i}_N"
        ),
    )

    def init(self, n_samples, m):
        return _zeros(n_samples, m)

    def update(self, acc, out):
        return array_namespace(out).maximum(acc, out.tensions)

    def finalize(self, acc, duration):
        return {"max_tension_N": np.max(acc, axis=-1), "max_tension_per_cable_N": acc}


class SlackFraction(Metric):
    """The fraction of the duration each cable is slack."""

    name = "slack_fraction"
    columns = (Column("slack_fraction", "", "slack fraction", cables="slack_fraction_{i}"),)

    def init(self, n_samples, m):
        return _zeros(n_samples, m)

    def update(self, acc, out):
        return acc + out.slack_time

    def finalize(self, acc, duration):
        return {"slack_fraction": acc / duration}


class ConfigurationChanges(Metric):
    """The number of cable-configuration changes, in all and per cable."""

    name = "configuration_changes"
    columns = (
        Column("configuration_changes", "", "configuration changes", headline=True),
        Column(
            "configuration_changes_per_cable",
            "",
            "configuration changes per cable",
            cables="configuration_changes_{i}",
        ),
    )

    def init(self, n_samples, m):
        return _zeros(n_samples, m, jnp.int64)

    def update(self, acc, out):
        return acc + (out.event_direction != 0)

    def finalize(self, acc, duration):
        return {"configuration_changes": acc.sum(-1), "configuration_changes_per_cable": acc}


class SolverSteps(Metric):
    """The periods whose FK missed its tolerance, and the flagged periods."""

    name = "solver_steps"
    columns = (
        Column("not_converged_steps", "", "periods not converged"),
        Column("flagged_steps", "", "flagged periods"),
    )

    def init(self, n_samples, m):
        zi = _zeros(n_samples, dtype=jnp.int64)
        return {"not_converged": zi, "flagged": zi}

    def update(self, acc, out):
        return {
            "not_converged": acc["not_converged"] + (~out.converged),
            "flagged": acc["flagged"] + (out.flags != 0),
        }

    def finalize(self, acc, duration):
        return {"not_converged_steps": acc["not_converged"], "flagged_steps": acc["flagged"]}


class Loss(Metric):
    """Whether, when and why a sample was lost (see the module docstring)."""

    name = "loss"
    columns = (
        Column("lost_steps", "", "lost periods"),
        Column("lost", "", "lost"),
        Column("lost_at_s", "s", "lost at (s)"),
        Column("loss_reason", "", "loss reason", codes=LOSS_REASONS),
        Column("loss_distance_m", "m", "loss distance (m)"),
    )

    def init(self, n_samples, m):
        zi = _zeros(n_samples, dtype=jnp.int64)
        return {"steps": zi, "lost": zi, "reason": zi, "distance": jnp.full((n_samples,), jnp.nan)}

    def update(self, acc, out):
        xp = array_namespace(out)
        known = acc["reason"] > 0  # the reason and distance of the period where it was lost
        return {
            "steps": acc["steps"] + 1,
            "lost": acc["lost"] + ~xp.isfinite(out.position_error),
            "reason": xp.where(known, acc["reason"], out.loss_reason),
            "distance": xp.where(known, acc["distance"], out.loss_distance),
        }

    def finalize(self, acc, duration):
        n, lost = acc["steps"].astype(float), acc["lost"]
        return {
            "lost_steps": lost,
            "lost": lost > 0,
            # the lost steps are the last ones: the sample was lost at the end of period n - lost
            "lost_at_s": np.where(lost > 0, duration * (n - lost + 1) / n, np.nan),
            "loss_reason": acc["reason"],
            "loss_distance_m": np.where(lost > 0, acc["distance"], np.nan),
        }


METRICS: tuple[Metric, ...] = (
    MaxAndMean("position_error", "m", headline=True),
    MaxAndMean("orientation_error", "rad"),
    TensionDeviation(),
    TensionDeviationPct(),
    MaxTension(),
    SlackFraction(),
    ConfigurationChanges(),
    SolverSteps(),
    Loss(),
)


def check_metrics(metrics: Iterable[Metric] | None) -> tuple[Metric, ...]:
    """The metrics as a tuple (None: `METRICS`), checked: `Metric` objects with unique names
    and unique column names."""
    metrics = METRICS if metrics is None else tuple(metrics)
    bad = [x for x in metrics if not isinstance(x, Metric)]
    if bad:
        raise TypeError(f"metrics: need Metric objects, got {bad[0]!r}")
    for what, names in (
        ("metric names", [x.name for x in metrics]),
        ("column names", [c.name for x in metrics for c in x.columns]),
    ):
        twice = sorted({s for s in names if names.count(s) > 1})
        if twice:
            raise ValueError(f"metrics: {what} must be unique, repeated: {twice}")
    return metrics


def init_all(metrics: tuple[Metric, ...], n_samples: int, m: int) -> dict[str, Any]:
    """The accumulator of every metric: {metric name: its accumulator}."""
    return {x.name: x.init(n_samples, m) for x in metrics}


def update_all(metrics: tuple[Metric, ...], acc: dict[str, Any], out) -> dict[str, Any]:
    """Every metric's accumulator with one period's step output folded in."""
    return {x.name: x.update(acc[x.name], out) for x in metrics}


def finalize_all(
    metrics: tuple[Metric, ...], acc: dict[str, Any], duration: float
) -> dict[str, np.ndarray]:
    """Every metric's results {column name: NumPy array with a leading sample axis}."""
    host = jax.tree_util.tree_map(np.asarray, acc)
    out: dict[str, np.ndarray] = {}
    for x in metrics:
        values = x.finalize(host[x.name], duration)
        want = [c.name for c in x.columns]
        if sorted(values) != sorted(want):
            raise ValueError(
                f"metrics: {x.name}.finalize gave {sorted(values)}, its columns are {want}"
            )
        out.update({c.name: np.asarray(values[c.name]) for c in x.columns})
    return out


def per_sample_columns(
    metrics: tuple[Metric, ...], values: dict[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """The results as per_sample's columns: a per-cable result as one column per cable
    (`Column.cables`), a coded one as its text (`Column.codes`)."""
    cols: dict[str, np.ndarray] = {}
    for x in metrics:
        for c in x.columns:
            v = values[c.name]
            if c.cables is not None:
                for i in range(v.shape[-1]):
                    cols[c.cables.format(i=i + 1)] = v[:, i]
            elif c.codes is not None:
                cols[c.name] = np.array([c.codes.get(int(k), "") for k in v], dtype=object)
            else:
                cols[c.name] = v
    return cols


def headline_columns(metrics: Iterable[Metric] | None = None) -> tuple[Column, ...]:
    """The columns of the report's headline tables, in list order (None: `METRICS`)."""
    return tuple(c for x in check_metrics(metrics) for c in x.columns if c.headline)
