"""Static settings of a simulation (SI units), in four groups: timing, control laws,
actuator, solver. Each group checks its own fields; `ControllerSettings` holds one of each.

They are hashable Python values, never traced: the engine compiles one program per settings.
`ControllerSettings.build(**options)` takes the options by name, whatever their group (the
form of the `controller:` section of a study config), and `settings.replace(**options)`
changes some of them.

Each option's admissible values are declared once, in its field's metadata (`option`):
``gt`` / ``ge`` (a lower bound), ``allow_inf`` (a float that may be +inf: "no bound"; the
others must be finite) and ``choices`` (the names a string may take). The groups check
them on construction (`check_options`), and the study schema of `experiments` builds its
``controller:`` fields from them, so that an option added here is an option of the YAML.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing

__all__ = [
    "ActuatorOptions",
    "ControlLaws",
    "ControllerSettings",
    "FlagThresholds",
    "SolverOptions",
    "Timing",
    "check_options",
    "option",
]

# The inner-loop laws by name: the built-in ones (`cdpr_jax.control.laws`), and any law
# registered later by `cdpr_jax.control.laws.register_law`, which appends its name here (a list
# kept here so that the settings and the config schema need no JAX).
LAW_NAMES = ["proportional", "velocity", "model_inversion"]
MEASURE_EVERY = ("outer", "inner")
TARGETS = ("target_time", "next_command")


def option(
    default,
    *,
    gt: float | None = None,
    ge: float | None = None,
    allow_inf: bool = False,
    choices: tuple[str, ...] | None = None,
):
    """A settings field with its admissible values in its metadata (see the module doc)."""
    meta = {"gt": gt, "ge": ge, "allow_inf": allow_inf, "choices": choices}
    return dataclasses.field(
        default=default, metadata={k: v for k, v in meta.items() if v is not None}
    )


@functools.cache
def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


def check_options(group) -> None:
    """Check every field of a settings group against its metadata (`option`); raise
    ValueError naming the field."""
    hints = _hints(type(group))
    for f in dataclasses.fields(group):
        meta, value, kind = f.metadata, getattr(group, f.name), hints[f.name]
        if "choices" in meta and value not in meta["choices"]:
            raise ValueError(f"{f.name}: unknown value {value!r}; choose one of {meta['choices']}")
        if kind is int:
            low = meta.get("ge", meta.get("gt", -math.inf))
            if isinstance(value, bool) or int(value) != value or int(value) < low:
                raise ValueError(f"{f.name}: must be an integer >= {low}, got {value!r}")
        elif kind is float:
            v = float(value)
            if math.isnan(v) or (math.isinf(v) and not meta.get("allow_inf", False)):
                raise ValueError(f"{f.name}: must be a finite number, got {v}")
            if "gt" in meta and not v > meta["gt"]:
                word = "positive" if meta["gt"] == 0 else f"> {meta['gt']}"
                raise ValueError(f"{f.name}: must be {word}, got {v}")
            if "ge" in meta and not v >= meta["ge"]:
                raise ValueError(f"{f.name}: must be >= {meta['ge']}, got {v}")


@dataclasses.dataclass(frozen=True)
class Timing:
    """The two loops' periods and the simulated time.

    Attributes:
        dt1: s, high-level period. dt2: s, inner period; dt1 must be a multiple of dt2.
        duration: s, simulated time (a multiple of dt1).
    """

    dt1: float = option(0.005, gt=0)
    dt2: float = option(0.001, gt=0)
    duration: float = option(10.0, gt=0)

    def __post_init__(self) -> None:
        check_options(self)
        ratio = self.dt1 / self.dt2
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ValueError(f"dt1: must be a multiple of dt2, got dt1={self.dt1}, dt2={self.dt2}")
        n1 = self.duration / self.dt1
        if abs(n1 - round(n1)) > 1e-9 * max(n1, 1) or round(n1) < 1:
            raise ValueError(f"duration: must be a multiple of dt1, got {self.duration}")

    @property
    def ratio(self) -> int:
        """Inner periods per high-level period."""
        return int(round(self.dt1 / self.dt2))

    @property
    def n_outer(self) -> int:
        """High-level periods in the duration."""
        return int(round(self.duration / self.dt1))

    @property
    def n_inner(self) -> int:
        """Inner periods in the duration."""
        return self.n_outer * self.ratio


@dataclasses.dataclass(frozen=True)
class ControlLaws:
    """What the two loops compute: the high level's aim and tension bounds, the inner law.

    Attributes:
        look_ahead: the high level aims at the desired pose of (k + look_ahead) dt1.
        tau_min, tau_max: N, bounds of the tension distribution.
        law: inner velocity law: "proportional" (Kp (l0c - l0m), the paper's example),
            "velocity" (Vc + kp (Vc - Vm), section 5) or "model_inversion" (the order that
            brings l0 to l0c at the target time by the actuator model). Its gains are
            per-sample traced values (`SampleParams`), not settings.
        measure_every: "outer" (l0m measured at k dt1 and held, as in the paper's example) or
            "inner" (measured at every l dt2).
        target: time horizon of the "velocity" and "model_inversion" laws: "target_time"
            ((k + look_ahead) dt1) or "next_command" ((k + 1) dt1).
    """

    look_ahead: int = option(2, ge=1)
    tau_min: float = option(0.0, ge=0)
    tau_max: float = option(math.inf, gt=0, allow_inf=True)
    law: str = option("proportional", choices=LAW_NAMES)
    measure_every: str = option("outer", choices=MEASURE_EVERY)
    target: str = option("target_time", choices=TARGETS)

    def __post_init__(self) -> None:
        check_options(self)
        if not (0 <= self.tau_min < self.tau_max):
            raise ValueError(
                f"tau_min/tau_max: need 0 <= tau_min < tau_max, got {self.tau_min}, {self.tau_max}"
            )


@dataclasses.dataclass(frozen=True)
class ActuatorOptions:
    """The winches' first-order velocity response.

    Attributes:
        time_constant: s, actuator time constant U (scalar: every cable).
        velocity_limit: m/s, bound on |order| (inf: none).
    """

    time_constant: float = option(0.1, gt=0)
    velocity_limit: float = option(math.inf, gt=0, allow_inf=True)

    def __post_init__(self) -> None:
        check_options(self)


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """How the forward kinematics (the elastic equilibrium) is solved along the run.

    Attributes:
        substeps: FK solves per inner period (>= 1); the intermediate solves detect and locate
            configuration changes inside the period (states are reported at period ends).
        newton_iterations: Newton iterations every FK solve gets from the warm start (>= 1;
            1: the secant predictor starts within O(dt2^2) of the equilibrium and one
            iteration meets `newton_tol`; see docs/performance.md).
        newton_extra_iterations: further Newton iterations, one at a time, for the samples
            whose first ones were not accepted (>= 0; gathered in small groups, so that a
            sample's result does not depend on the others and the work follows their number):
            safeguarded by a trust region and energy backtracking (the plain iteration where
            the full step is good). Samples that still miss go to the rescue (the damped
            solver from the previous pose; after a jump, the continuation of `jump_pieces`).
            The event search (`locate_events`) runs newton_iterations +
            newton_extra_iterations plain iterations per FK solve.
        newton_tol: N, residual tolerance of the FK (raised, per sample, to float64's floor
            of stiff cables where it is below it: `physics.statics.residual_tolerance`).
        locate_events: locate every cable-configuration change in time by a safeguarded
            secant on the event function (True), or by linear interpolation of it between
            the FK solves (False: cheaper, first order in dt2).
        branch_radius: m, the farthest the platform may move in one FK solve (one inner
            period or substep) and still count as the same kinematic branch. An
            equilibrium found farther away is another branch (the quasi-static model cannot
            say how the platform would get there): the sample is then lost (NaN pose,
            `not_converged`, `lost_steps`), never continued on a silently different branch.
        jump_pieces: pieces of the continuation in the rest lengths that follows a jump of the
            real rest lengths (a fresh measurement error at the encoder) when the fast path
            (the tangent predictor and Newton iterations) does not reach an equilibrium within
            `branch_radius`: the rest lengths move from before to after the jump in this many
            equal pieces, each solved by the damped FK from the piece before (>= 1).
    """

    substeps: int = option(1, ge=1)
    newton_iterations: int = option(1, ge=1)
    newton_extra_iterations: int = option(10, ge=0)
    newton_tol: float = option(1e-9, gt=0)
    locate_events: bool = True
    branch_radius: float = option(0.05, gt=0)
    jump_pieces: int = option(4, ge=1)

    def __post_init__(self) -> None:
        check_options(self)


_GROUPS = {
    "timing": Timing,
    "laws": ControlLaws,
    "actuator": ActuatorOptions,
    "solver": SolverOptions,
}


@dataclasses.dataclass(frozen=True)
class ControllerSettings:
    """Static settings of the two-loop controller and of the simulation: one of each group.

    `ControllerSettings.build(dt1=..., law=..., newton_tol=...)` routes every option to its
    group; `OPTIONS` maps each option's name to its group's name.
    """

    timing: Timing = Timing()
    laws: ControlLaws = ControlLaws()
    actuator: ActuatorOptions = ActuatorOptions()
    solver: SolverOptions = SolverOptions()

    def __post_init__(self) -> None:
        for name, cls in _GROUPS.items():
            if not isinstance(getattr(self, name), cls):
                raise TypeError(f"{name}: need a {cls.__name__}, got {getattr(self, name)!r}")

    @classmethod
    def build(cls, **options) -> ControllerSettings:
        """Settings from options given by name (any group); the others keep their defaults."""
        return cls().replace(**options)

    def replace(self, **options) -> ControllerSettings:
        """A copy with the named options changed (any group)."""
        unknown = sorted(set(options) - set(OPTIONS))
        if unknown:
            raise TypeError(f"unknown controller option(s) {unknown}; known: {sorted(OPTIONS)}")
        groups = {}
        for name in _GROUPS:
            mine = {k: v for k, v in options.items() if OPTIONS[k] == name}
            group = getattr(self, name)
            groups[name] = dataclasses.replace(group, **mine) if mine else group
        return ControllerSettings(**groups)

    def options(self) -> dict:
        """Every option by name (the inverse of `build`)."""
        return {
            f.name: getattr(getattr(self, group), f.name)
            for group, cls in _GROUPS.items()
            for f in dataclasses.fields(cls)
        }


OPTIONS: dict[str, str] = {
    f.name: group for group, cls in _GROUPS.items() for f in dataclasses.fields(cls)
}


@dataclasses.dataclass(frozen=True)
class FlagThresholds:
    """When a period is flagged for rigorous re-verification (SI units).

    Attributes:
        near_slack_tension: N, a taut cable under this tension is near slack.
        near_slack_gap: m, a slack cable with l0 - rho under this gap is near taut.
        condition: a stiffness-matrix condition estimate above this is ill-conditioned.
    """

    near_slack_tension: float = option(1e-3, ge=0)
    near_slack_gap: float = option(1e-6, ge=0)
    condition: float = option(1e8, gt=0)

    def __post_init__(self) -> None:
        check_options(self)
