"""How the real stiffness of each cable is drawn: one small class per distribution.

Every distribution is a frozen dataclass whose fields are its parameters (checked when it is
made), with a class-level `kind` (its name in a study config) and two methods: `draw(key,
nominal)` for one sample and `from_unit(u, nominal)`, the same law as a function of uniforms on
[0, 1] (its inverse CDF, used by the Sobol analysis). Defining a subclass with a new `kind`
registers it (`STIFFNESS_KINDS`); `stiffness_model(kind, **parameters)` makes one by name.

The shipped kinds, per cable, from the real cables' nominal ``K`` (N/m):

- ``"nominal"``: ``K = K_nominal``.
- ``"fixed"``: ``K = values`` (the paper's case 2: 1050, 900, 950, 1020, 1010, 1000, 1040, 980).
- ``"uniform_pct"``: ``K = K_nominal (1 + U(-p, p))``, ``p = fraction`` in [0, 1) (0.05: +-5 %).
- ``"normal"``: mean ``K_nominal``, standard deviation ``fraction K_nominal``, conditioned on
  ``K > 0`` (a normal truncated at 0, identical in law to rejecting and resampling the
  non-positive draws; drawn with ``jax.random.truncated_normal``, so no loop).
- ``"lognormal"``: ``K = K_nominal exp(sigma_log N(0, 1))`` (median ``K_nominal``).

All kinds give ``K > 0``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.scipy.special import ndtr, ndtri
from jax.typing import ArrayLike

__all__ = [
    "STIFFNESS_KINDS",
    "FixedStiffness",
    "LogNormalStiffness",
    "NominalStiffness",
    "NormalStiffness",
    "StiffnessModel",
    "UniformStiffness",
    "sample_stiffness",
    "stiffness_model",
]

STIFFNESS_KINDS: dict[str, type[StiffnessModel]] = {}


def _finite(name: str, value: Any) -> float:
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{name}: must be finite, got {value}")
    return x


def _nonnegative(model, name: str) -> None:
    v = _finite(name, getattr(model, name))
    if v < 0.0:
        raise ValueError(f"{name}: must be >= 0, got {v}")
    object.__setattr__(model, name, v)


@dataclasses.dataclass(frozen=True)
class StiffnessModel:
    """Base of the stiffness distributions (see the module docstring). Subclass it with a new
    `kind` and its parameters as dataclass fields to add one."""

    kind: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        if cls.kind:
            STIFFNESS_KINDS[cls.kind] = cls

    @property
    def random(self) -> bool:
        """Whether the draws differ from sample to sample."""
        return False

    def draw(self, key: Array, nominal: Array) -> Array:
        """The real stiffness (m,) N/m of one sample from its key and the nominal (m,)."""
        raise NotImplementedError

    def from_unit(self, u: Array, nominal: Array) -> Array:
        """The real stiffness (..., m) from uniforms u (..., m) on [0, 1] (inverse CDF)."""
        raise ValueError(f"stiffness kind {self.kind!r} is not random")


def stiffness_model(kind: str = "nominal", **parameters) -> StiffnessModel:
    """The stiffness distribution `kind` with its parameters, by name (ValueError naming the
    field for an unknown kind or a parameter the kind does not have)."""
    if kind not in STIFFNESS_KINDS:
        raise ValueError(f"kind: unknown value {kind!r}; expected one of {tuple(STIFFNESS_KINDS)}")
    cls = STIFFNESS_KINDS[kind]
    fields = {f.name for f in dataclasses.fields(cls)}
    for name, value in parameters.items():
        if name not in fields and value is not None:
            raise ValueError(f"{name}: not a parameter of stiffness kind {kind!r}")
    return cls(**{k: v for k, v in parameters.items() if k in fields})


@dataclasses.dataclass(frozen=True)
class NominalStiffness(StiffnessModel):
    """K = K_nominal."""

    kind: ClassVar[str] = "nominal"

    def draw(self, key, nominal):
        return nominal


@dataclasses.dataclass(frozen=True)
class FixedStiffness(StiffnessModel):
    """K = values (N/m, one per cable, all > 0), the same for every sample."""

    kind: ClassVar[str] = "fixed"
    values: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.values is None:
            raise ValueError("values: required for stiffness kind 'fixed'")
        vals = np.asarray(self.values, dtype=np.float64)
        if vals.ndim != 1 or vals.size == 0:
            raise ValueError(f"values: expected a 1-d list of stiffnesses, got {vals.shape}")
        if not np.all(np.isfinite(vals)) or np.any(vals <= 0.0):
            raise ValueError(f"values: stiffnesses must be finite and > 0, got {vals.tolist()}")
        object.__setattr__(self, "values", tuple(float(v) for v in vals))

    def draw(self, key, nominal):
        (m,) = nominal.shape
        if len(self.values) != m:
            raise ValueError(f"values: {len(self.values)} stiffnesses given for {m} cables")
        return jnp.asarray(self.values, dtype=jnp.float64)


@dataclasses.dataclass(frozen=True)
class UniformStiffness(StiffnessModel):
    """K = K_nominal (1 + U(-fraction, fraction)), fraction in [0, 1)."""

    kind: ClassVar[str] = "uniform_pct"
    fraction: float = 0.0

    def __post_init__(self) -> None:
        fraction = _finite("fraction", self.fraction)
        if not 0.0 <= fraction < 1.0:
            raise ValueError(
                f"fraction: must be >= 0 (and < 1 for 'uniform_pct', so that K > 0), got {fraction}"
            )
        object.__setattr__(self, "fraction", fraction)

    @property
    def random(self) -> bool:
        return self.fraction > 0

    def draw(self, key, nominal):
        (m,) = nominal.shape
        u = jax.random.uniform(key, (m,), jnp.float64, -self.fraction, self.fraction)
        return nominal * (1.0 + u)

    def from_unit(self, u, nominal):
        return nominal * (1.0 + self.fraction * (2.0 * u - 1.0))


@dataclasses.dataclass(frozen=True)
class NormalStiffness(StiffnessModel):
    """K normal with mean K_nominal and standard deviation fraction K_nominal, truncated at 0."""

    kind: ClassVar[str] = "normal"
    fraction: float = 0.0

    def __post_init__(self) -> None:
        _nonnegative(self, "fraction")

    @property
    def random(self) -> bool:
        return self.fraction > 0

    def draw(self, key, nominal):
        (m,) = nominal.shape
        if self.fraction == 0.0:
            return nominal
        lower = -1.0 / self.fraction  # K > 0 in standard units
        z = jax.random.truncated_normal(key, lower, jnp.inf, (m,), jnp.float64)
        return nominal * (1.0 + self.fraction * z)

    def from_unit(self, u, nominal):
        a = ndtr(-1.0 / self.fraction)  # the normal is truncated at K = 0
        return nominal * (1.0 + self.fraction * ndtri(a + u * (1.0 - a)))


@dataclasses.dataclass(frozen=True)
class LogNormalStiffness(StiffnessModel):
    """K = K_nominal exp(sigma_log N(0, 1)) (median K_nominal), sigma_log >= 0."""

    kind: ClassVar[str] = "lognormal"
    sigma_log: float = 0.0

    def __post_init__(self) -> None:
        _nonnegative(self, "sigma_log")

    @property
    def random(self) -> bool:
        return self.sigma_log > 0

    def draw(self, key, nominal):
        (m,) = nominal.shape
        z = jax.random.normal(key, (m,), jnp.float64)
        return nominal * jnp.exp(self.sigma_log * z)

    def from_unit(self, u, nominal):
        return nominal * jnp.exp(self.sigma_log * ndtri(u))


def sample_stiffness(model: StiffnessModel, key: Array, nominal: ArrayLike) -> Array:
    """Draw the real stiffness of every cable for one sample.

    Args:
        model: the stiffness distribution (static).
        key: a ``jax.random`` key (one per sample; vmap over split keys for a batch).
        nominal: ``(m,)`` N/m, the real cables' nominal stiffness (> 0).

    Returns:
        ``(m,)`` N/m float64, all > 0.

    Raises:
        ValueError: for ``"fixed"`` when ``len(values) != m`` (a static shape check).

    >>> import jax
    >>> model = stiffness_model("uniform_pct", fraction=0.05)
    >>> sample_stiffness(model, jax.random.key(0), jnp.full(8, 1000.0)).shape
    (8,)
    """
    nominal = jnp.asarray(nominal, dtype=jnp.float64)
    if nominal.ndim != 1:
        raise ValueError(f"nominal: expected shape (m,), got {nominal.shape}")
    return model.draw(key, nominal)
