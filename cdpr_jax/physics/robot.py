"""Robot geometry, mass and cable properties as a JAX pytree, and its YAML loader."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Robot", "RobotFileError", "check_stiffness", "load_robot", "robot_from_dict"]


class RobotFileError(ValueError):
    """A robot description (file or arrays) is malformed; the message names the field."""


_ARRAYS = (
    "exit_points",
    "platform_points",
    "mass",
    "centre_of_mass",
    "gravity",
    "stiffness",
    "tension_min",
    "tension_max",
)


@jax.tree_util.register_pytree_node_class
class Robot:
    """A cable-driven parallel robot with m linear elastic cables (SI units).

    Args:
        exit_points: (m, 3) m, cable exit points A_i on the base, world frame (z up).
        platform_points: (m, 3) m, attachment points b_i, platform frame.
        mass: kg, platform mass (> 0).
        stiffness: (m,) or scalar, N/m, cable stiffness K_i (> 0); tension K_i (rho_i - l0_i).
        centre_of_mass: (3,) m, platform frame.
        gravity: m/s^2, magnitude of gravity, acting along -z.
        tension_min, tension_max: (m,) or scalar, N, the tensions the cables are rated for
            (default 0 and +inf). The tension distribution uses the controller's bounds
            (`ControlLaws.tau_min` / `tau_max`), not these; a study config is refused when
            its controller's range leaves the rated one (`cdpr-mc validate`).
        name: label used in reports.

    Example:
        >>> import numpy as np, cdpr_jax
        >>> A = np.array([[-1., -1, 2], [1, -1, 2], [1, 1, 2], [-1, 1, 2]])
        >>> r = cdpr_jax.Robot(A, np.zeros((4, 3)), mass=1.0, stiffness=1000.0)
        >>> r.n_cables
        4
    """

    def __init__(
        self,
        exit_points,
        platform_points,
        mass,
        stiffness,
        centre_of_mass=(0.0, 0.0, 0.0),
        gravity=9.81,
        tension_min=0.0,
        tension_max=math.inf,
        name: str = "robot",
    ):
        a = _as_array("exit_points", exit_points, 2)
        m = a.shape[0]
        if a.shape != (m, 3) or m < 1:
            raise RobotFileError(f"exit_points: expected shape (m, 3), got {a.shape}")
        b = _as_array("platform_points", platform_points, 2)
        if b.shape != (m, 3):
            raise RobotFileError(
                f"platform_points: expected shape ({m}, 3) to match exit_points, got {b.shape}"
            )
        mass_ = float(_as_array("mass", mass, 0))
        if not mass_ > 0:
            raise RobotFileError(f"mass: must be positive (kg), got {mass_}")
        k = _per_cable("stiffness", stiffness, m)
        if not np.all(k > 0) or not np.all(np.isfinite(k)):
            raise RobotFileError(f"stiffness: every cable needs a finite positive N/m, got {k}")
        c = _as_array("centre_of_mass", centre_of_mass, 1)
        if c.shape != (3,):
            raise RobotFileError(f"centre_of_mass: expected shape (3,), got {c.shape}")
        g = float(_as_array("gravity", gravity, 0))
        if not g >= 0:
            raise RobotFileError(f"gravity: must be >= 0 (m/s^2), got {g}")
        tmin = _per_cable("tension_min", tension_min, m, allow_inf=False)
        tmax = _per_cable("tension_max", tension_max, m, allow_inf=True)
        if np.any(tmin < 0):
            raise RobotFileError(f"tension_min: must be >= 0 N, got {tmin}")
        if np.any(tmax <= tmin):
            raise RobotFileError(f"tension_max: must exceed tension_min, got {tmax} vs {tmin}")
        if _duplicate_pairs(a, b):
            raise RobotFileError("exit_points/platform_points: two cables are identical")
        self.exit_points = jnp.asarray(a)
        self.platform_points = jnp.asarray(b)
        self.mass = jnp.asarray(mass_)
        self.stiffness = jnp.asarray(k)
        self.centre_of_mass = jnp.asarray(c)
        self.gravity = jnp.asarray(g)
        self.tension_min = jnp.asarray(tmin)
        self.tension_max = jnp.asarray(tmax)
        self.name = str(name)

    @property
    def n_cables(self) -> int:
        return int(self.exit_points.shape[0])

    @property
    def weight(self):
        """Gravity wrench on the platform, force part (3,) N: (0, 0, -m g)."""
        return jnp.stack([0.0 * self.mass, 0.0 * self.mass, -self.mass * self.gravity])

    def replace(self, **changes: Any) -> Robot:
        """A copy with some fields replaced (validated again, so values must be concrete)."""
        kwargs = {k: getattr(self, k) for k in _ARRAYS}
        kwargs["name"] = self.name
        kwargs.update(changes)
        return Robot(**{k: np.asarray(v) if k != "name" else v for k, v in kwargs.items()})

    def tree_flatten(self):
        return tuple(getattr(self, k) for k in _ARRAYS), self.name

    @classmethod
    def tree_unflatten(cls, name, children):
        # Bypass validation: under jit/vmap the leaves are tracers.
        obj = object.__new__(cls)
        for k, v in zip(_ARRAYS, children, strict=True):
            setattr(obj, k, v)
        obj.name = name
        return obj

    def __repr__(self) -> str:
        return f"Robot(name={self.name!r}, cables={self.n_cables}, mass={float(self.mass):g} kg)"


def check_stiffness(name: str, value, m: int, *, scalar: bool = True) -> np.ndarray:
    """(m,) float64 N/m: a per-cable stiffness argument `name` checked on the host (before
    any computation), one value for every cable where `scalar` (broadcast). Raises
    ValueError naming `name` unless it is m (or, where `scalar`, one) finite positive
    numbers: a NaN, zero, negative or infinite stiffness is no cable. The shared check of
    every stiffness argument of the public API (`simulate`, `Study`, `command_schedule`)."""
    want = f"{m} finite positive values (N/m)" + (", or one for every cable" if scalar else "")
    try:
        k = np.array(value, dtype=np.float64)  # a copy
    except (TypeError, ValueError):
        raise ValueError(f"{name}: need {want}, got {value!r}") from None
    if scalar and k.ndim == 0:
        k = np.full(m, float(k))
    if k.shape != (m,):
        raise ValueError(f"{name}: need {want}, got shape {k.shape}: {value!r}")
    if not np.all(np.isfinite(k) & (k > 0)):
        raise ValueError(f"{name}: need {want}, got {k}")
    return k


def _duplicate_pairs(a: np.ndarray, b: np.ndarray) -> bool:
    ab = np.concatenate([a, b], axis=1)
    return len(np.unique(ab, axis=0)) < len(ab)


def _as_array(field: str, value, ndim: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RobotFileError(f"{field}: not numeric ({exc})") from None
    if arr.ndim != ndim:
        raise RobotFileError(f"{field}: expected {ndim}-d array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise RobotFileError(f"{field}: contains NaN or inf")
    return arr


def _per_cable(field: str, value, m: int, allow_inf: bool = False) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RobotFileError(f"{field}: not numeric ({exc})") from None
    if arr.ndim == 0:
        arr = np.full(m, float(arr))
    if arr.shape != (m,):
        raise RobotFileError(f"{field}: expected a scalar or {m} values, got shape {arr.shape}")
    bad = np.isnan(arr) | (np.isinf(arr) if not allow_inf else np.isneginf(arr))
    if np.any(bad):
        raise RobotFileError(f"{field}: contains NaN or inf")
    return arr


_FILE_KEYS = {"name", "source", *_ARRAYS, "notes"}
_REQUIRED = ("exit_points", "platform_points", "mass", "stiffness")


def robot_from_dict(data: Mapping[str, Any], origin: str = "robot") -> Robot:
    """Build a Robot from a mapping with the keys of `configs/robots/*.yaml`."""
    if not isinstance(data, Mapping):
        raise RobotFileError(f"{origin}: expected a mapping of fields, got {type(data).__name__}")
    unknown = sorted(set(data) - _FILE_KEYS)
    if unknown:
        raise RobotFileError(f"{origin}: unknown field(s) {unknown}; allowed: {sorted(_FILE_KEYS)}")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise RobotFileError(f"{origin}: missing required field(s) {missing}")
    kwargs = {k: data[k] for k in _ARRAYS if k in data}
    for k in ("tension_max",):
        if isinstance(kwargs.get(k), str) and kwargs[k].strip().lower() in ("inf", ".inf"):
            kwargs[k] = math.inf
    try:
        return Robot(**kwargs, name=str(data.get("name", origin)))
    except RobotFileError as exc:
        raise RobotFileError(f"{origin}: {exc}") from None


def load_robot(path: str | Path, **overrides: Any) -> Robot:
    """Read a robot YAML file (see `configs/robots/`); keyword overrides replace fields.

    Raises RobotFileError naming the file and the field when the file is malformed.
    """
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        hint = ""
        if not path.suffix and len(path.parts) == 1:  # a shipped robot's name, perhaps
            hint = (
                f"; a shipped robot by its name: load_robot(experiments.robot_path({str(path)!r}))"
            )
        raise RobotFileError(f"{path}: cannot read ({exc.strerror}){hint}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise RobotFileError(f"{path}: not valid YAML ({exc})") from None
    if isinstance(data, Mapping):
        data = {**data, **overrides}
    return robot_from_dict(data, origin=str(path))
