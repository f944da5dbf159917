"""Uncertainty models of a Monte-Carlo sample: rest-length error and start-pose error (the
real cable stiffness: `cdpr_jax.uncertainty.stiffness`).

Sampling uses explicit ``jax.random`` keys and float64; the model objects are frozen,
validated dataclasses (static configuration), the sampled values are ``jax.Array``.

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
from jax import Array
from jax.typing import ArrayLike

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
