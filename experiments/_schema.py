"""The study schema: frozen pydantic v2 models, one per top-level block of a study YAML file.

Every model forbids unknown keys and is strict about types (see `Number` below). Units are
SI (m, s, N, N/m, kg) except the measurement error, which is given in its stated ``unit``.
See ``docs/experiments.md`` for every field.
The ``controller:`` fields are those of ``cdpr_jax.settings`` (built from its dataclasses:
an option added there is an option here). These models hold structure and per-field checks
only; cross-field physical checks (dt1 a multiple of dt2, the trajectory inside the
workspace, ...) live in ``experiments._config`` so that they can name the offending field
and line.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    Strict,
    create_model,
    field_validator,
    model_validator,
)

import certify  # imports no JAX
from cdpr_jax.settings import OPTIONS, ControllerSettings, FlagThresholds  # imports no JAX

# The models are strict (`_Model`): an integer field takes an int, not 4.0, "4" or true; a
# boolean field takes true or false, not 1 or "yes"; a float field takes an int or a float,
# not true or "1.0". One exception: YAML 1.1 (PyYAML's safe loader) reads a number in
# exponent notation without a dot or without a signed exponent (`1.0e8`, `1e-9`, `5.0e4`) as
# text; such a text is read as the number it is (`Number`), as YAML 1.2 reads it. YAML 1.1's
# booleans yes / no / on / off are text already (`_config.load_yaml`, YAML 1.2's booleans).
_EXPONENT_TEXT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def exponent_text(value: Any) -> Any:
    """A text in exponent notation (``"1.0e8"``) as its float; any other value unchanged."""
    if isinstance(value, str) and _EXPONENT_TEXT.fullmatch(value.strip()):
        return float(value)
    return value


def number(**constraints: Any) -> Any:
    """A float field (pydantic `Field` constraints: gt, ge, allow_inf_nan, ...) that reads
    exponent text as its number."""
    return Annotated[float, Field(**constraints), BeforeValidator(exponent_text)]


Number = number()
# Every number is finite unless it says otherwise (PosFloatOrInf: +inf means "no bound").
Finite = number(allow_inf_nan=False)
PosFloat = number(gt=0, allow_inf_nan=False)
PosFloatOrInf = number(gt=0)
NonNegFloat = number(ge=0, allow_inf_nan=False)
# A YAML sequence is a list: a tuple field takes one (its items stay strict).
Vec3 = Annotated[tuple[Finite, Finite, Finite], Strict(False)]
Matrix3 = Annotated[tuple[Vec3, Vec3, Vec3], Strict(False)]
UnitFraction = number(gt=0, le=1)
# One value, or one per cable
PerCable = Number | list[Number]
# the seeds of jax.random.key: 64-bit integers
Seed = Annotated[int, Field(ge=-(2**63), lt=2**63)]


def _certify_time_budget() -> float | None:
    """certify's default time budget per step."""
    return certify.DEFAULT_TIME_BUDGET


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


def _positive_values(name: str, value: Any) -> Any:
    vals = value if isinstance(value, list | tuple) else [value]
    for v in vals:
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(f"{name} must be finite and > 0 N/m, got {v}")
    return value


def _tension_values(name: str, value: Any, allow_inf: bool) -> Any:
    vals = value if isinstance(value, list | tuple) else [value]
    for v in vals:
        if math.isnan(v) or v < 0 or (math.isinf(v) and not allow_inf):
            bound = "finite and >= 0" if not allow_inf else ">= 0 (or +inf)"
            raise ValueError(f"{name} must be {bound} N, got {v}")
    return value


class RobotConfig(_Model):
    """A robot file (name under ``configs/robots/`` or a path) and/or inline fields.

    Inline fields override those of the file; without ``file`` the fields describe the whole
    robot (``exit_points``, ``platform_points``, ``mass``, ``stiffness`` required).
    """

    file: str | None = None
    name: str | None = None
    exit_points: list[Vec3] | None = None
    platform_points: list[Vec3] | None = None
    mass: PosFloat | None = None
    centre_of_mass: Vec3 | None = None
    gravity: NonNegFloat | None = None
    stiffness: PerCable | None = None
    tension_min: PerCable | None = None
    tension_max: PerCable | None = None

    @model_validator(mode="before")
    @classmethod
    def _shorthand(cls, data: Any) -> Any:
        return {"file": data} if isinstance(data, str) else data

    @field_validator("stiffness")
    @classmethod
    def _stiffness_positive(cls, v: Any) -> Any:
        return v if v is None else _positive_values("stiffness", v)

    @field_validator("tension_min", "tension_max")
    @classmethod
    def _tensions(cls, v: Any, info) -> Any:
        allow_inf = info.field_name == "tension_max"
        return v if v is None else _tension_values(info.field_name, v, allow_inf)

    @model_validator(mode="after")
    def _complete(self) -> RobotConfig:
        if self.file is None:
            missing = [
                k
                for k in ("exit_points", "platform_points", "mass", "stiffness")
                if not getattr(self, k)
            ]
            if missing:
                raise ValueError(f"without 'file', the robot needs the fields {missing}")
        return self

    def overrides(self) -> dict[str, Any]:
        """The inline fields that are set (robot-file keys)."""
        return {k: v for k, v in self.model_dump().items() if k != "file" and v is not None}


class _Orientation(_Model):
    orientation: Matrix3 | None = None
    orientation_end: Matrix3 | None = None


class CircleConfig(_Orientation):
    """``cdpr_jax.Circle``: centre m, radius m, period s (duration = revolutions period)."""

    kind: Literal["circle"]
    centre: Vec3
    radius: PosFloat
    period: PosFloat
    normal: Vec3 = (0.0, 0.0, 1.0)
    start_angle: Finite = 0.0
    time_law: Literal["constant", "quintic"] = "constant"
    revolutions: PosFloat = 1.0
    in_plane_axis: Vec3 | None = None

    @property
    def duration(self) -> float:
        return self.revolutions * self.period


class LineConfig(_Orientation):
    """``cdpr_jax.Line``: start and end m, duration s."""

    kind: Literal["line"]
    start: Vec3
    end: Vec3
    duration: PosFloat
    time_law: Literal["constant", "quintic"] = "quintic"


class ViaPointsConfig(_Orientation):
    """``cdpr_jax.ViaPoints``: points (k, 3) m at times (k,) s."""

    kind: Literal["via_points"]
    points: list[Vec3] = Field(min_length=2)
    times: list[NonNegFloat] = Field(min_length=2)
    interpolation: Literal["quintic", "cubic"] = "quintic"

    @model_validator(mode="after")
    def _times(self) -> ViaPointsConfig:
        if len(self.times) != len(self.points):
            raise ValueError(f"times: {len(self.times)} times for {len(self.points)} points")
        if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
            raise ValueError("times: must be strictly increasing")
        return self

    @property
    def duration(self) -> float:
        return self.times[-1]


TrajectoryConfig = Annotated[
    CircleConfig | LineConfig | ViaPointsConfig, Field(discriminator="kind")
]


def _option_type(kind: type, meta: Any) -> Any:
    """The pydantic type of a settings option from its metadata (`cdpr_jax.settings.option`)."""
    if "choices" in meta:
        return Literal[tuple(meta["choices"])]
    if kind is float:
        bounds = {k: meta[k] for k in ("gt", "ge") if k in meta}
        return number(allow_inf_nan=meta.get("allow_inf", False), **bounds)
    if kind is int:
        return Annotated[int, Field(**{k: meta[k] for k in ("gt", "ge") if k in meta})]
    return kind


# Options whose default in a study differs from the library's: the trajectory's duration.
_STUDY_DEFAULTS: dict[str, Any] = {"duration": None}


def _fields_of(cls) -> dict[str, Any]:
    """One schema field per field of a settings dataclass (`cdpr_jax.settings.option`): type,
    bounds and default from the dataclass."""
    out: dict[str, Any] = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        kind = _option_type(hints[f.name], f.metadata)
        if f.name in _STUDY_DEFAULTS:
            out[f.name] = (kind | None, _STUDY_DEFAULTS[f.name])
        else:
            out[f.name] = (kind, f.default)
    return out


def _option_fields() -> dict[str, Any]:
    """One schema field per option of `cdpr_jax.ControllerSettings`, every group's in order."""
    out: dict[str, Any] = {}
    for group in dataclasses.fields(ControllerSettings):
        out |= _fields_of(typing.get_type_hints(ControllerSettings)[group.name])
    return out


class _ControllerBase(_Model):
    def options(self) -> dict[str, Any]:
        """The `cdpr_jax.ControllerSettings` options (``duration`` None: the trajectory's)."""
        return {name: getattr(self, name) for name in OPTIONS}


ControllerConfig = create_model(
    "ControllerConfig",
    __base__=_ControllerBase,
    __module__=__name__,
    __doc__="""``cdpr_jax.ControllerSettings`` (every option of its groups, flat, with the
    settings' defaults and bounds) plus the inner-loop gains (SI units).

    ``duration`` defaults to the trajectory's; gains default to ``cdpr_jax.default_gains``
    (Kp = 1 / (look_ahead dt1) 1/s, kp = 1).
    """,
    **_option_fields(),
    proportional_gain=(PosFloat | None, None),
    velocity_gain=(NonNegFloat | None, None),
)


class StiffnessConfig(_Model):
    """``cdpr_jax.StiffnessModel``: how the real stiffness is drawn from the assumed one. The
    kinds are those of `cdpr_jax.STIFFNESS_KINDS` (a test ties the two lists); a new kind's
    parameters are fields here too."""

    kind: Literal["nominal", "fixed", "uniform_pct", "normal", "lognormal"] = "nominal"
    values: list[Number] | None = None
    fraction: NonNegFloat = 0.0
    sigma_log: NonNegFloat = 0.0

    @field_validator("values")
    @classmethod
    def _values_positive(cls, v: Any) -> Any:
        return v if v is None else _positive_values("values", v)

    @model_validator(mode="after")
    def _consistent(self) -> StiffnessConfig:
        if self.kind == "fixed" and self.values is None:
            raise ValueError("values: required for stiffness kind 'fixed'")
        if self.kind != "fixed" and self.values is not None:
            raise ValueError(f"values: only used by kind 'fixed', not {self.kind!r}")
        if self.kind == "uniform_pct" and self.fraction >= 1.0:
            raise ValueError(f"fraction: must be < 1 for 'uniform_pct', got {self.fraction}")
        return self


class MeasurementErrorConfig(_Model):
    """``cdpr_jax.MeasurementErrorModel``; ``unit`` is required when there is an error."""

    distribution: Literal["none", "uniform", "normal"] = "none"
    low: Finite = 0.0
    high: Finite = 0.0
    mean: Finite = 0.0
    std: NonNegFloat = 0.0
    unit: Literal["m", "cm", "mm"] | None = None
    mode: Literal["fresh", "bias"] = "fresh"
    location: Literal["feedback", "encoder"] = "feedback"

    @model_validator(mode="after")
    def _consistent(self) -> MeasurementErrorConfig:
        if self.distribution != "none" and self.unit is None:
            raise ValueError("unit: required ('m', 'cm' or 'mm') when distribution is not 'none'")
        if self.low > self.high:
            raise ValueError(f"low: must be <= high, got low={self.low}, high={self.high}")
        return self


class InitialPoseErrorConfig(_Model):
    """``cdpr_jax.InitialPoseErrorModel``: the platform starts off the trajectory's first pose
    by a translation (``position``, m) and a rotation vector (``orientation``, rad) per
    component: half-widths for ``uniform``, standard deviations for ``normal``."""

    distribution: Literal["none", "uniform", "normal"] = "none"
    position: NonNegFloat = 0.0
    orientation: NonNegFloat = 0.0


class UncertaintyConfig(_Model):
    """Real stiffness, the controller's assumed stiffness, the measurement error and the
    error of the start pose. stiffness_nominal (N/m, one value or one per cable): the nominal
    the real stiffness is drawn around; default: the controller's assumed stiffness
    (stiffness_assumed, else the robot file's)."""

    stiffness: StiffnessConfig = StiffnessConfig()
    stiffness_assumed: PerCable | None = None
    stiffness_nominal: PerCable | None = None
    measurement_error: MeasurementErrorConfig = MeasurementErrorConfig()
    initial_pose_error: InitialPoseErrorConfig = InitialPoseErrorConfig()

    @field_validator("stiffness_assumed")
    @classmethod
    def _assumed_positive(cls, v: Any) -> Any:
        return v if v is None else _positive_values("stiffness_assumed", v)

    @field_validator("stiffness_nominal")
    @classmethod
    def _nominal_positive(cls, v: Any) -> Any:
        return v if v is None else _positive_values("stiffness_nominal", v)


class MonteCarloConfig(_Model):
    """Arguments of ``cdpr_jax.run_montecarlo``."""

    samples: Annotated[int, Field(ge=1)]
    seed: Seed = 0
    chunk_steps: Annotated[int, Field(ge=1)] = 500
    trace_samples: Annotated[tuple[Annotated[int, Field(ge=0)], ...], Strict(False)] = (0,)
    record_capacity: Annotated[int, Field(ge=0)] = 1000
    band_stride: Annotated[int, Field(ge=1)] = 10

    @model_validator(mode="after")
    def _traces(self) -> MonteCarloConfig:
        bad = [i for i in self.trace_samples if i >= self.samples]
        if bad:
            raise ValueError(f"trace_samples: {bad} not below samples = {self.samples}")
        return self


FlagsConfig = create_model(
    "FlagsConfig",
    __base__=_Model,
    __module__=__name__,
    __doc__="``cdpr_jax.FlagThresholds`` (its fields, defaults and bounds): N, m, a condition.",
    **_fields_of(FlagThresholds),
)


class CertificationConfig(_Model):
    """Re-verification of flagged steps by ``certify`` (the fast interval pass, the
    ball-arithmetic path for what it leaves).

    stream: certify every flagged step beside the simulation (the engine's record sink, loky
    workers, or the workers of ``--cluster``'s Dask cluster; records.jsonl then keeps the
    refuted and undecided steps and a sample of ``keep_certified`` certified ones); false:
    certify the records kept in records.jsonl after the run (``record_capacity`` of them at
    most). max_steps / fraction: verify a
    random subset of the kept records instead (only without stream). chunk_size: records per
    worker task; time_budget: s per step on the ball-arithmetic path (null: none; default
    certify's, 5 s unless $CERTIFY_TIME_BUDGET says otherwise).
    """

    enabled: bool = False
    stream: bool = True
    max_steps: Annotated[int, Field(ge=1)] | None = None
    fraction: UnitFraction | None = None
    n_jobs: Annotated[int, Field(ge=1)] = 1
    pose_tolerance: PosFloat | None = None
    keep_certified: Annotated[int, Field(ge=0)] = 1000
    chunk_size: Annotated[int, Field(ge=1)] = certify.CHUNK_SIZE
    time_budget: PosFloat | None = Field(default_factory=_certify_time_budget)

    @model_validator(mode="after")
    def _one_subset(self) -> CertificationConfig:
        if self.max_steps is not None and self.fraction is not None:
            raise ValueError("max_steps, fraction: give at most one of them")
        if self.stream and self.enabled and (self.max_steps or self.fraction):
            raise ValueError(
                "max_steps, fraction: a subset applies only with stream: false (streaming "
                "certifies every flagged step)"
            )
        return self


class OutputsConfig(_Model):
    figures: bool = True
    timeseries: bool = True


class SweepConfig(_Model):
    """``grid``: cartesian product; ``zip``: lists of equal length taken together.

    Both may be given: the zip group is then one more axis of the grid.
    Keys are dotted field paths of the study (``controller.dt2``).
    """

    grid: dict[str, list[Any]] = {}
    zip: dict[str, list[Any]] = {}

    @model_validator(mode="after")
    def _nonempty(self) -> SweepConfig:
        if not self.grid and not self.zip:
            raise ValueError("a sweep needs a 'grid' or a 'zip' block")
        for block in (self.grid, self.zip):
            for path, values in block.items():
                if not values:
                    raise ValueError(f"{path}: needs at least one value")
                if path.split(".")[0] == "sweep":
                    raise ValueError(f"{path}: a sweep cannot sweep itself")
        lengths = {len(v) for v in self.zip.values()}
        if len(lengths) > 1:
            raise ValueError(f"zip: all lists need the same length, got {sorted(lengths)}")
        return self


class ClusterConfig(_Model):
    """A batch-system cluster of Dask workers (dask-jobqueue), named in ``clusters:`` and
    chosen by ``--cluster NAME`` (docs/scaling.md). Each job runs ``processes`` worker
    processes sharing its ``cores`` and ``memory``; ``jobs`` jobs are asked for."""

    kind: Literal["slurm", "pbs", "lsf"]
    cores: Annotated[int, Field(ge=1)]
    memory: Annotated[str, Field(min_length=1)]
    # HH:MM:SS as SLURM and PBS take it; LSF gets [hours:]minutes, the seconds rounded up
    walltime: Annotated[str, Field(pattern=r"^\d+(:\d{1,2}){0,3}$")] = "01:00:00"
    queue: str | None = None
    account: str | None = None
    processes: Annotated[int, Field(ge=1)] = 1
    jobs: Annotated[int, Field(ge=1)] = 1
    job_extra_directives: list[str] = []
    job_script_prologue: list[str] = []
    local_directory: str | None = None
    interface: str | None = None

    @field_validator("memory")
    @classmethod
    def _memory(cls, v: str) -> str:
        if not re.fullmatch(r"\s*\d+(\.\d+)?\s*([KMGTP]i?B|[KMGTP]|B)?\s*", v, re.IGNORECASE):
            raise ValueError(f"memory: a size such as '16GB' or '4GiB', got {v!r}")
        return v

    @model_validator(mode="after")
    def _split(self) -> ClusterConfig:
        if self.processes > self.cores:
            raise ValueError(
                f"processes: {self.processes} worker processes per job need at least as many "
                f"cores, got cores = {self.cores}"
            )
        return self


FigureName = Literal[
    "max_position_error_m",
    "mean_position_error_m",
    "max_orientation_error_rad",
    "mean_orientation_error_rad",
    "max_tension_deviation_N",
    "mean_tension_deviation_N",
    "max_tension_deviation_pct",
    "mean_tension_deviation_pct",
]
RiskName = Literal["mean", "quantile", "cvar"]
OptimiserName = Literal[
    "adam",
    "adamw",
    "adamax",
    "adabelief",
    "adagrad",
    "amsgrad",
    "lamb",
    "lion",
    "nadam",
    "novograd",
    "radam",
    "rmsprop",
    "sgd",
    "yogi",
]
Level = number(gt=0, lt=1)


class TuneVariableConfig(_Model):
    """Bounds of one decision variable (``cdpr_jax.Variable``), SI units."""

    lower: Number
    upper: Number
    initial: Number | None = None
    scale: Literal["linear", "log"] = "linear"

    @model_validator(mode="after")
    def _bounds(self) -> TuneVariableConfig:
        if not (math.isfinite(self.lower) and math.isfinite(self.upper)):
            raise ValueError("lower, upper: must be finite")
        if not self.lower < self.upper:
            raise ValueError(f"upper: must exceed lower = {self.lower:g}, got {self.upper:g}")
        if self.initial is not None and not self.lower <= self.initial <= self.upper:
            raise ValueError(f"initial: {self.initial:g} outside [{self.lower:g}, {self.upper:g}]")
        if self.scale == "log" and self.lower <= 0:
            raise ValueError("lower: a log scale needs lower > 0")
        return self


class TuneObjectiveConfig(_Model):
    """``cdpr_jax.Objective``: a risk measure of one figure over the samples; ``temperature``
    (the figure's unit) smooths a maximum for the gradient."""

    figure: FigureName
    risk: RiskName = "mean"
    level: Level = 0.95
    temperature: PosFloat | None = None


class TuneConstraintConfig(TuneObjectiveConfig):
    """``cdpr_jax.Constraint``: the risk measure kept under ``limit`` (the figure's unit) by
    the penalty weight (max(0, value / limit - 1))^2."""

    risk: RiskName = "quantile"
    limit: PosFloat
    weight: NonNegFloat = 100.0


class TuneOptimiserConfig(_Model):
    """An optax optimiser by name, its learning rate (in units of the variables' ranges),
    the step limit and early stopping."""

    name: OptimiserName = "adam"
    learning_rate: PosFloat = 0.05
    steps: Annotated[int, Field(ge=1)] = 40
    patience: Annotated[int, Field(ge=1)] = 8
    tolerance: NonNegFloat = 1e-4


class TuneHeldoutConfig(_Model):
    """The before/after comparison: ``samples`` fresh samples from ``seed`` (run_montecarlo)."""

    samples: Annotated[int, Field(ge=2)] = 256
    seed: int = 1


class TuneSensitivityConfig(_Model):
    """Gradients of the mean figures (``samples`` samples) and Sobol indices (``sobol_base``
    (D + 2) runs, a power of 2) at the tuned settings."""

    enabled: bool = True
    samples: Annotated[int, Field(ge=2)] = 64
    sobol_base: Annotated[int, Field(ge=2)] = 64
    seed: int = 2
    figures: list[FigureName] | None = None

    @field_validator("sobol_base")
    @classmethod
    def _power_of_two(cls, v: int) -> int:
        if v & (v - 1):
            raise ValueError(f"sobol_base: must be a power of 2, got {v}")
        return v


class TuneConfig(_Model):
    """``cdpr-mc tune``: decision variables with bounds (keys: proportional_gain,
    velocity_gain, tau_min, stiffness_assumed, velocity_limit), the objective and
    constraints, the training samples (common random numbers), the optimiser, the held-out
    evaluation and the sensitivity analysis. See docs/experiments.md."""

    samples: Annotated[int, Field(ge=1)] = 64
    seed: int = 0
    variables: dict[
        Literal[
            "proportional_gain", "velocity_gain", "tau_min", "stiffness_assumed", "velocity_limit"
        ],
        TuneVariableConfig,
    ] = Field(min_length=1)
    objective: TuneObjectiveConfig
    constraints: list[TuneConstraintConfig] = []
    optimiser: TuneOptimiserConfig = TuneOptimiserConfig()
    heldout: TuneHeldoutConfig = TuneHeldoutConfig()
    sensitivity: TuneSensitivityConfig = TuneSensitivityConfig()


SECTIONS: dict[str, Any] = {
    "robot": RobotConfig,
    "trajectory": TrajectoryConfig,
    "controller": ControllerConfig,
    "uncertainty": UncertaintyConfig,
    "montecarlo": MonteCarloConfig,
    "flags": FlagsConfig,
    "certification": CertificationConfig,
    "outputs": OutputsConfig,
    "sweep": SweepConfig,
    "tune": TuneConfig,
    "clusters": dict[str, ClusterConfig],
}
REQUIRED = ("robot", "trajectory")


class StudyConfig(_Model):
    """A validated study: build the cdpr_jax objects with ``experiments.build``."""

    name: str | None = None
    description: str | None = None
    seed: Seed = 0
    robot: RobotConfig
    trajectory: TrajectoryConfig
    controller: ControllerConfig = ControllerConfig()
    uncertainty: UncertaintyConfig = UncertaintyConfig()
    montecarlo: MonteCarloConfig | None = None
    flags: FlagsConfig = FlagsConfig()
    certification: CertificationConfig = CertificationConfig()
    outputs: OutputsConfig = OutputsConfig()
    sweep: SweepConfig | None = None
    tune: TuneConfig | None = None
    # Dask clusters for --cluster NAME (not part of a result: no sweep point depends on it)
    clusters: dict[str, ClusterConfig] = {}
    # Where the file was read from (resolves relative robot paths); not part of the schema.
    source: str | None = None

    @property
    def duration(self) -> float:
        """Simulated time (s): ``controller.duration`` or the trajectory's duration."""
        c = self.controller.duration
        return float(self.trajectory.duration if c is None else c)
