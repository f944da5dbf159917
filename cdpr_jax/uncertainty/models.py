"""Uncertainty models of a Monte-Carlo sample: real cable stiffness and rest-length error.

Sampling uses explicit ``jax.random`` keys and float64; the model objects are frozen,
validated dataclasses (static configuration), the sampled values are ``jax.Array``.

Stiffness (:class:`StiffnessModel`, kinds :data:`STIFFNESS_KINDS`), per cable, from the
controller's nominal ``K`` (N/m):

- ``"nominal"``: ``K = K_nominal``.
- ``"fixed"``: ``K = values`` (the paper's case 2: 1050, 900, 950, 1020, 1010, 1000, 1040, 980).
- ``"uniform_pct"``: ``K = K_nominal (1 + U(-p, p))``, ``p = fraction`` in [0, 1) (0.05: +-5 %).
- ``"normal"``: mean ``K_nominal``, standard deviation ``fraction K_nominal``, conditioned on
  ``K > 0`` (a normal truncated at 0, identical in law to rejecting and resampling the
  non-positive draws; drawn with ``jax.random.truncated_normal``, so no loop).
- ``"lognormal"``: ``K = K_nominal exp(sigma_log N(0, 1))`` (median ``K_nominal``).

All kinds give ``K > 0``.

Rest-length measurement error (:class:`MeasurementErrorModel`) ``e`` (m), per cable:
``distribution`` ``"none"`` / ``"uniform"`` on ``[low, high]`` / ``"normal"`` (``mean``,
``std``), given in ``unit`` (``"m"``, ``"cm"`` or ``"mm"``; converted to metres). The paper's
range ``[-0.01, 0.1]`` has no unit: it says the mean ``l0`` is "about 800" while CoGiRo's cables
are about 9.5 m long, which points to centimetres, and 1 mm of rest-length error is 1 N of
tension at ``K = 1000 N/m`` (the paper's tension errors are about 0.5 N); in metres the error
would be 10 cm, 250 times the cables' elongation (0.4 mm). Say which reading a study uses.

``mode``: ``"fresh"`` draws a new error at every measurement, from
``jax.random.fold_in(key, j)`` for measurement index ``j`` (reproducible whatever the chunking
of time); ``"bias"`` draws one error per sample and cable (from ``key``) used for every ``j``.

``location`` fixes what the error perturbs; in both cases ``l0m - l0_real = e``:

- ``"feedback"``: the actuator state is the real rest length ``l0``; the loop's feedback reads
  ``l0m = l0 + e`` (:func:`measured_rest_length`), and the physics uses ``l0``.
- ``"encoder"``: the actuator state is the encoder reading ``l0_enc`` and the loop sees it
  exactly (``l0m = l0_enc``), but the real rest length the physics uses is
  ``l0_real = l0_enc - e`` (:func:`real_rest_length`): e.g. a calibration offset (bias) or
  slip (fresh) between drum and cable. With ``"fresh"`` the noise then enters the physics
  unfiltered by the loop; with ``"feedback"`` it passes through the loop's dynamics.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

STIFFNESS_KINDS = ("nominal", "fixed", "uniform_pct", "normal", "lognormal")
ERROR_DISTRIBUTIONS = ("none", "uniform", "normal")
UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
ERROR_MODES = ("fresh", "bias")
ERROR_LOCATIONS = ("feedback", "encoder")


def _check_choice(name: str, value: str, allowed) -> None:
    if value not in allowed:
        raise ValueError(f"{name}: unknown value {value!r}; expected one of {tuple(allowed)}")


def _finite(name: str, value: Any) -> float:
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{name}: must be finite, got {value}")
    return x


@dataclasses.dataclass(frozen=True)
class StiffnessModel:
    """How the real stiffness of each cable is drawn (see the module docstring).

    Attributes:
        kind: one of :data:`STIFFNESS_KINDS`.
        values: ``(m,)`` N/m, the real stiffnesses for ``"fixed"`` (all > 0); else ``None``.
        fraction: ``p`` of ``"uniform_pct"`` (in [0, 1)) or the relative standard deviation of
            ``"normal"`` (>= 0).
        sigma_log: standard deviation of ``log K`` for ``"lognormal"`` (>= 0).
    """

    kind: str = "nominal"
    values: tuple[float, ...] | None = None
    fraction: float = 0.0
    sigma_log: float = 0.0

    def __post_init__(self) -> None:
        _check_choice("kind", self.kind, STIFFNESS_KINDS)
        if self.kind == "fixed":
            if self.values is None:
                raise ValueError("values: required for stiffness kind 'fixed'")
            vals = np.asarray(self.values, dtype=np.float64)
            if vals.ndim != 1 or vals.size == 0:
                raise ValueError(f"values: expected a 1-d list of stiffnesses, got {vals.shape}")
            if not np.all(np.isfinite(vals)) or np.any(vals <= 0.0):
                raise ValueError(f"values: stiffnesses must be finite and > 0, got {vals.tolist()}")
            object.__setattr__(self, "values", tuple(float(v) for v in vals))
        elif self.values is not None:
            raise ValueError(f"values: only used by kind 'fixed', not {self.kind!r}")
        fraction = _finite("fraction", self.fraction)
        if fraction < 0.0 or (self.kind == "uniform_pct" and fraction >= 1.0):
            raise ValueError(
                f"fraction: must be >= 0 (and < 1 for 'uniform_pct', so that K > 0), got {fraction}"
            )
        sigma_log = _finite("sigma_log", self.sigma_log)
        if sigma_log < 0.0:
            raise ValueError(f"sigma_log: must be >= 0, got {sigma_log}")
        object.__setattr__(self, "fraction", fraction)
        object.__setattr__(self, "sigma_log", sigma_log)


def sample_stiffness(model: StiffnessModel, key: Array, nominal: ArrayLike) -> Array:
    """Draw the real stiffness of every cable for one sample.

    Args:
        model: the stiffness model (static).
        key: a ``jax.random`` key (one per sample; vmap over split keys for a batch).
        nominal: ``(m,)`` N/m, the stiffness the controller assumes (> 0).

    Returns:
        ``(m,)`` N/m float64, all > 0.

    Raises:
        ValueError: for ``"fixed"`` when ``len(values) != m`` (a static shape check).

    >>> import jax
    >>> model = StiffnessModel("uniform_pct", fraction=0.05)
    >>> sample_stiffness(model, jax.random.key(0), jnp.full(8, 1000.0)).shape
    (8,)
    """
    nominal = jnp.asarray(nominal, dtype=jnp.float64)
    if nominal.ndim != 1:
        raise ValueError(f"nominal: expected shape (m,), got {nominal.shape}")
    (m,) = nominal.shape
    if model.kind == "nominal":
        return nominal
    if model.kind == "fixed":
        if len(model.values) != m:
            raise ValueError(f"values: {len(model.values)} stiffnesses given for {m} cables")
        return jnp.asarray(model.values, dtype=jnp.float64)
    if model.kind == "uniform_pct":
        u = jax.random.uniform(key, (m,), jnp.float64, -model.fraction, model.fraction)
        return nominal * (1.0 + u)
    if model.kind == "normal":
        if model.fraction == 0.0:
            return nominal
        lower = -1.0 / model.fraction  # K > 0 in standard units
        z = jax.random.truncated_normal(key, lower, jnp.inf, (m,), jnp.float64)
        return nominal * (1.0 + model.fraction * z)
    z = jax.random.normal(key, (m,), jnp.float64)  # "lognormal"
    return nominal * jnp.exp(model.sigma_log * z)


@dataclasses.dataclass(frozen=True)
class MeasurementErrorModel:
    """Error on the rest length measured by the inner loop (see the module docstring).

    Attributes:
        distribution: one of :data:`ERROR_DISTRIBUTIONS` (default ``"none"``: the paper's
            case 1).
        low, high: bounds of ``"uniform"``, in ``unit`` (``low <= high``).
        mean, std: of ``"normal"``, in ``unit`` (``std >= 0``).
        unit: ``"m"``, ``"cm"`` or ``"mm"``; values are converted to metres.
        mode: ``"fresh"`` (new error at every measurement) or ``"bias"`` (one per sample).
        location: ``"feedback"`` or ``"encoder"``.
    """

    distribution: str = "none"
    low: float = 0.0
    high: float = 0.0
    mean: float = 0.0
    std: float = 0.0
    unit: str = "m"
    mode: str = "fresh"
    location: str = "feedback"

    def __post_init__(self) -> None:
        _check_choice("distribution", self.distribution, ERROR_DISTRIBUTIONS)
        _check_choice("unit", self.unit, UNITS)
        _check_choice("mode", self.mode, ERROR_MODES)
        _check_choice("location", self.location, ERROR_LOCATIONS)
        for name in ("low", "high", "mean", "std"):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))
        if self.low > self.high:
            raise ValueError(f"low: must be <= high, got low={self.low}, high={self.high}")
        if self.std < 0.0:
            raise ValueError(f"std: must be >= 0, got {self.std}")

    @property
    def scale(self) -> float:
        """Metres per ``unit``."""
        return UNITS[self.unit]


def measurement_error(
    model: MeasurementErrorModel, key: Array, step_index: ArrayLike, m: int
) -> Array:
    """Rest-length measurement error ``e`` (m) of the ``m`` cables at measurement ``step_index``.

    Args:
        model: the error model (static).
        key: the sample's measurement-error key (the same key for every measurement).
        step_index: integer measurement index ``j`` (may be traced; counts measurements, i.e.
            inner periods or outer periods per the inner loop's ``measure_every``).
        m: number of cables (static).

    Returns:
        ``(m,)`` m float64. ``"fresh"``: drawn from ``jax.random.fold_in(key, j)``;
        ``"bias"``: drawn from ``key``, the same for every ``j``.
    """
    if model.distribution == "none":
        return jnp.zeros((m,), jnp.float64)
    if model.mode == "fresh":
        key = jax.random.fold_in(key, step_index)
    if model.distribution == "uniform":
        lo, hi = model.low * model.scale, model.high * model.scale
        return jax.random.uniform(key, (m,), jnp.float64, lo, hi)
    z = jax.random.normal(key, (m,), jnp.float64)
    return model.scale * (model.mean + model.std * z)


def measured_rest_length(model: MeasurementErrorModel, l0_state: ArrayLike, error: ArrayLike):
    """Rest length ``(m,)`` m the inner loop reads, from the actuator state ``(m,)`` m.

    ``"feedback"``: ``l0_state + e`` (the state is the real rest length);
    ``"encoder"``: ``l0_state`` (the state is the encoder reading, seen exactly).
    """
    l0_state = jnp.asarray(l0_state)
    return l0_state + error if model.location == "feedback" else l0_state


def real_rest_length(model: MeasurementErrorModel, l0_state: ArrayLike, error: ArrayLike):
    """Rest length ``(m,)`` m the physics uses, from the actuator state ``(m,)`` m.

    ``"feedback"``: ``l0_state``; ``"encoder"``: ``l0_state - e``.
    """
    l0_state = jnp.asarray(l0_state)
    return l0_state if model.location == "feedback" else l0_state - error


POSE_ERROR_DISTRIBUTIONS = ("none", "uniform", "normal")


@dataclasses.dataclass(frozen=True)
class InitialPoseErrorModel:
    """Error of the pose the platform starts from: it is not where the trajectory starts.

    Each sample draws an offset ``(dp, dtheta)``: a translation ``dp`` (m) and a world-frame
    rotation vector ``dtheta`` (rad), every component independently ``"uniform"`` on
    ``[-position, position]`` / ``[-orientation, orientation]`` or ``"normal"`` with those
    standard deviations (``"none"``: no offset). The platform starts at rest at
    ``p0 + dp``, ``exp([dtheta]x) R0`` (``p0, R0``: the trajectory's first pose) with the
    actuators holding the rest lengths the high level would command for that pose
    (``rho - tau* / K_assumed`` with the optimal tensions there); the equilibrium with the
    sample's real stiffness is then solved from it, as for the nominal start. The controller
    is not told: its first command aims at the trajectory.

    Attributes:
        distribution: one of :data:`POSE_ERROR_DISTRIBUTIONS`.
        position: m, half-width (uniform) or standard deviation (normal) per axis, >= 0.
        orientation: rad, the same for each rotation-vector component, >= 0.
    """

    distribution: str = "none"
    position: float = 0.0
    orientation: float = 0.0

    def __post_init__(self) -> None:
        _check_choice("distribution", self.distribution, POSE_ERROR_DISTRIBUTIONS)
        for name in ("position", "orientation"):
            v = _finite(name, getattr(self, name))
            if v < 0.0:
                raise ValueError(f"{name}: must be >= 0, got {v}")
            object.__setattr__(self, name, v)

    @property
    def active(self) -> bool:
        """Whether the start pose is perturbed at all."""
        return self.distribution != "none" and (self.position > 0 or self.orientation > 0)


def initial_pose_offset(model: InitialPoseErrorModel, key: Array) -> Array:
    """The offset ``(dp (m), dtheta (rad))`` of one sample's start pose, shape ``(6,)``."""
    scale = jnp.asarray([model.position] * 3 + [model.orientation] * 3, jnp.float64)
    if not model.active:
        return jnp.zeros((6,), jnp.float64)
    if model.distribution == "uniform":
        return scale * jax.random.uniform(key, (6,), jnp.float64, -1.0, 1.0)
    return scale * jax.random.normal(key, (6,), jnp.float64)
