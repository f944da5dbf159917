"""Desired platform trajectories, evaluated in NumPy float64.

A trajectory is sampled once per study (the desired poses at the high-level instants), outside
the batched loop, so it is plain NumPy. Every trajectory follows the :class:`Trajectory`
protocol: ``duration`` (s), ``position(t) -> (n, 3)`` m and ``rotation(t) -> (n, 3, 3)``
(world <- platform) for times ``t`` of shape ``(n,)`` s. Time runs from 0 to ``duration``;
outside that range the trajectory holds its first / last pose (``t`` is clipped).

Time laws (:data:`TIME_LAWS`) map the normalised time ``tau = t / duration`` in [0, 1] to the
progress ``s(tau)`` in [0, 1]:

- ``"constant"``: ``s = tau`` (constant speed; starts and stops at full speed).
- ``"quintic"``: ``s = 10 tau^3 - 15 tau^4 + 6 tau^5`` (rest to rest: zero velocity and
  acceleration at both ends).

Orientation: ``orientation`` (3, 3) is held constant unless ``orientation_end`` is given, in
which case ``R(t) = R0 exp(s(tau) [w]x)`` with ``w = log(R0^T R1)`` (slerp via the rotation
vector) and the same time law as the position.

:func:`make_trajectory` builds one from a kind name (:data:`TRAJECTORIES`) and keywords.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import numpy as np

from cdpr_jax.physics.kinematics import skew

TIME_LAWS = ("constant", "quintic")
_ROTATION_TOL = 1e-9


class Trajectory(Protocol):
    """What the simulator needs from a desired trajectory."""

    @property
    def duration(self) -> float: ...

    def position(self, t: np.ndarray) -> np.ndarray: ...

    def rotation(self, t: np.ndarray) -> np.ndarray: ...


def time_law_progress(time_law: str, tau: np.ndarray) -> np.ndarray:
    """Progress ``s(tau)`` in [0, 1] of a time law, for ``tau`` ``(n,)`` (clipped to [0, 1])."""
    tau = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)
    if time_law == "constant":
        return tau
    if time_law == "quintic":
        return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))
    raise ValueError(f"time_law: unknown value {time_law!r}; expected one of {TIME_LAWS}")


# ---------------------------------------------------------------- rotations (NumPy)


def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vectors ``(n, 3)`` rad -> rotation matrices ``(n, 3, 3)``."""
    w = np.asarray(w, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1)
    a = np.sinc(theta / np.pi)  # sin(theta)/theta, exact at 0
    b = 0.5 * np.sinc(theta / (2.0 * np.pi)) ** 2  # (1 - cos theta)/theta^2, no cancellation
    k = skew(w, np)
    return np.eye(3) + a[:, None, None] * k + b[:, None, None] * (k @ k)


def matrix_to_rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` -> rotation vector ``(3,)`` rad (angle in [0, pi]).

    Via the unit quaternion (Shepperd's method), robust near 0 and near pi.
    """
    r = np.asarray(r, dtype=np.float64)
    tr = np.trace(r)
    i = int(np.argmax([tr, r[0, 0], r[1, 1], r[2, 2]]))
    if i == 0:
        w = 0.5 * np.sqrt(1.0 + tr)
        v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (4.0 * w)
    else:
        a, b, c = (i - 1, i % 3, (i + 1) % 3)
        v = np.zeros(3)
        v[a] = 0.5 * np.sqrt(1.0 + r[a, a] - r[b, b] - r[c, c])
        w = (r[c, b] - r[b, c]) / (4.0 * v[a])
        v[b] = (r[b, a] + r[a, b]) / (4.0 * v[a])
        v[c] = (r[c, a] + r[a, c]) / (4.0 * v[a])
    if w < 0.0:
        w, v = -w, -v
    norm_v = float(np.linalg.norm(v))
    if norm_v == 0.0:
        return np.zeros(3)
    return 2.0 * np.arctan2(norm_v, w) * v / norm_v


def _as_rotation(name: str, value: Any) -> np.ndarray:
    r = np.array(value, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"{name}: expected a finite (3, 3) rotation matrix, got shape {r.shape}")
    if np.max(np.abs(r.T @ r - np.eye(3))) > _ROTATION_TOL or np.linalg.det(r) <= 0.0:
        raise ValueError(f"{name}: not a rotation matrix (R^T R != I or det(R) <= 0)")
    r.setflags(write=False)
    return r


def _as_vector(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    v = np.array(value, dtype=np.float64)
    if v.shape != shape or not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: expected finite values of shape {shape}, got {v.shape}")
    v.setflags(write=False)
    return v


def _positive(name: str, value: Any) -> float:
    x = float(value)
    if not (x > 0.0 and np.isfinite(x)):
        raise ValueError(f"{name}: must be finite and > 0, got {value}")
    return x


def _times(t: Any) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"t: expected shape (n,), got {t.shape}")
    return t


class _Oriented:
    """Shared orientation logic: constant, or interpolated from ``orientation`` to the end."""

    orientation: np.ndarray
    orientation_end: np.ndarray | None

    def _init_orientation(self) -> None:
        r0 = _as_rotation("orientation", self.orientation)
        object.__setattr__(self, "orientation", r0)
        if self.orientation_end is not None:
            r1 = _as_rotation("orientation_end", self.orientation_end)
            object.__setattr__(self, "orientation_end", r1)
            w = matrix_to_rotvec(r0.T @ r1)  # body-frame rotation vector from R0 to R1
        else:
            w = np.zeros(3)
        object.__setattr__(self, "_rotvec", w)

    def _rotation_at(self, s: np.ndarray) -> np.ndarray:
        r0 = self.orientation
        if self.orientation_end is None:
            return np.broadcast_to(r0, (s.shape[0], 3, 3)).copy()
        return r0[None, :, :] @ rotvec_to_matrix(s[:, None] * self._rotvec[None, :])


@dataclasses.dataclass(frozen=True, eq=False)
class Circle(_Oriented):
    """Circle of ``radius`` (m) about ``centre`` (m) in the plane normal to ``normal``.

    Position ``centre + radius (cos a e1 + sin a e2)`` with ``a(t) = start_angle +
    2 pi revolutions s(t / duration)``, ``duration = revolutions * period`` (s). In-plane axes:
    ``e1`` = the world x axis projected on the plane and normalised (the world y axis instead
    when ``|normal . x| > 0.9 |normal|``), unless ``in_plane_axis`` is given (projected
    likewise); ``e2 = n x e1`` (so the motion is anticlockwise about ``normal``).

    ``time_law="constant"`` moves at the constant angular speed ``2 pi / period`` over the whole
    duration, starting and stopping at full speed (a velocity step at t = 0: the controller
    starts with a tracking transient). ``"quintic"`` is rest to rest over the whole duration
    (``period`` is then the mean time per revolution; the peak speed is 15/8 of the mean).
    The paper does not state the speed of its circle (centre (0, 0, 2), radius 1).
    """

    centre: Any
    radius: float
    period: float
    normal: Any = (0.0, 0.0, 1.0)
    start_angle: float = 0.0
    time_law: str = "constant"
    revolutions: float = 1.0
    orientation: Any = dataclasses.field(default_factory=lambda: np.eye(3))
    orientation_end: Any = None
    in_plane_axis: Any = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", _as_vector("centre", self.centre, (3,)))
        object.__setattr__(self, "radius", _positive("radius", self.radius))
        object.__setattr__(self, "period", _positive("period", self.period))
        object.__setattr__(self, "revolutions", _positive("revolutions", self.revolutions))
        if not np.isfinite(float(self.start_angle)):
            raise ValueError(f"start_angle: must be finite, got {self.start_angle}")
        object.__setattr__(self, "start_angle", float(self.start_angle))
        time_law_progress(self.time_law, np.zeros(1))  # validates the name
        n = _as_vector("normal", self.normal, (3,))
        if np.linalg.norm(n) == 0.0:
            raise ValueError("normal: must be a non-zero vector")
        n = n / np.linalg.norm(n)
        object.__setattr__(self, "normal", n)
        if self.in_plane_axis is None:
            ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) <= 0.9 else np.array([0.0, 1.0, 0.0])
        else:
            ref = _as_vector("in_plane_axis", self.in_plane_axis, (3,))
        e1 = ref - np.dot(ref, n) * n
        if np.linalg.norm(e1) < 1e-9 * max(1.0, float(np.linalg.norm(ref))):
            raise ValueError("in_plane_axis: must not be parallel to normal")
        e1 = e1 / np.linalg.norm(e1)
        object.__setattr__(self, "_axes", (e1, np.cross(n, e1)))
        self._init_orientation()

    @property
    def duration(self) -> float:
        """``revolutions * period`` (s)."""
        return self.revolutions * self.period

    def angle(self, t: np.ndarray) -> np.ndarray:
        """Polar angle ``(n,)`` rad in the plane at times ``t`` ``(n,)`` s."""
        s = time_law_progress(self.time_law, _times(t) / self.duration)
        return self.start_angle + 2.0 * np.pi * self.revolutions * s

    def position(self, t: np.ndarray) -> np.ndarray:
        """Positions ``(n, 3)`` m at times ``t`` ``(n,)`` s."""
        a = self.angle(t)
        e1, e2 = self._axes
        return self.centre[None, :] + self.radius * (
            np.cos(a)[:, None] * e1[None, :] + np.sin(a)[:, None] * e2[None, :]
        )

    def rotation(self, t: np.ndarray) -> np.ndarray:
        """Rotations ``(n, 3, 3)`` at times ``t`` ``(n,)`` s."""
        return self._rotation_at(time_law_progress(self.time_law, _times(t) / self.duration))


@dataclasses.dataclass(frozen=True, eq=False)
class Line(_Oriented):
    """Straight segment from ``start`` to ``end`` (m) in ``duration`` (s) with ``time_law``.

    Default ``"quintic"``: rest to rest. ``"constant"``: constant speed, velocity steps at both
    ends.
    """

    start: Any
    end: Any
    duration: float
    time_law: str = "quintic"
    orientation: Any = dataclasses.field(default_factory=lambda: np.eye(3))
    orientation_end: Any = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _as_vector("start", self.start, (3,)))
        object.__setattr__(self, "end", _as_vector("end", self.end, (3,)))
        object.__setattr__(self, "duration", _positive("duration", self.duration))
        time_law_progress(self.time_law, np.zeros(1))
        self._init_orientation()

    def _progress(self, t: np.ndarray) -> np.ndarray:
        return time_law_progress(self.time_law, _times(t) / self.duration)

    def position(self, t: np.ndarray) -> np.ndarray:
        """Positions ``(n, 3)`` m at times ``t`` ``(n,)`` s."""
        s = self._progress(t)
        return self.start[None, :] + s[:, None] * (self.end - self.start)[None, :]

    def rotation(self, t: np.ndarray) -> np.ndarray:
        """Rotations ``(n, 3, 3)`` at times ``t`` ``(n,)`` s."""
        return self._rotation_at(self._progress(t))


INTERPOLATIONS = ("quintic", "cubic")


@dataclasses.dataclass(frozen=True, eq=False)
class ViaPoints(_Oriented):
    """Through ``points`` ``(k, 3)`` m at ``times`` ``(k,)`` s (strictly increasing, ``>= 0``).

    ``interpolation``:

    - ``"quintic"`` (default): each segment is a rest-to-rest quintic, so the platform stops
      (zero velocity and acceleration) at every via point.
    - ``"cubic"``: one C2 cubic spline through all points with zero velocity at the first and
      last point only (clamped spline); it passes the inner points without stopping.

    ``duration = times[-1]``; before ``times[0]`` the first point is held. The orientation is
    constant, or goes from ``orientation`` to ``orientation_end`` with a quintic law over
    ``[times[0], times[-1]]``.
    """

    points: Any
    times: Any
    interpolation: str = "quintic"
    orientation: Any = dataclasses.field(default_factory=lambda: np.eye(3))
    orientation_end: Any = None

    def __post_init__(self) -> None:
        p = np.array(self.points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 2 or not np.all(np.isfinite(p)):
            raise ValueError(f"points: expected finite values of shape (k >= 2, 3), got {p.shape}")
        t = _as_vector("times", self.times, (p.shape[0],))
        if t[0] < 0.0 or np.any(np.diff(t) <= 0.0):
            raise ValueError("times: must be >= 0 and strictly increasing")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(
                f"interpolation: unknown value {self.interpolation!r}; "
                f"expected one of {INTERPOLATIONS}"
            )
        p.setflags(write=False)
        object.__setattr__(self, "points", p)
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "_velocities", _clamped_spline_velocities(p, t))
        self._init_orientation()

    @property
    def duration(self) -> float:
        """``times[-1]`` (s)."""
        return float(self.times[-1])

    def position(self, t: np.ndarray) -> np.ndarray:
        """Positions ``(n, 3)`` m at times ``t`` ``(n,)`` s."""
        tk, p = self.times, self.points
        t = np.clip(_times(t), tk[0], tk[-1])
        i = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, tk.shape[0] - 2)
        h = tk[i + 1] - tk[i]
        tau = (t - tk[i]) / h
        dp = p[i + 1] - p[i]
        if self.interpolation == "quintic":
            return p[i] + time_law_progress("quintic", tau)[:, None] * dp
        v = self._velocities
        h00 = 2 * tau**3 - 3 * tau**2 + 1  # cubic Hermite basis
        h10 = tau**3 - 2 * tau**2 + tau
        h01 = -2 * tau**3 + 3 * tau**2
        h11 = tau**3 - tau**2
        return (
            h00[:, None] * p[i]
            + (h10 * h)[:, None] * v[i]
            + h01[:, None] * p[i + 1]
            + (h11 * h)[:, None] * v[i + 1]
        )

    def rotation(self, t: np.ndarray) -> np.ndarray:
        """Rotations ``(n, 3, 3)`` at times ``t`` ``(n,)`` s."""
        t0, t1 = self.times[0], self.times[-1]
        return self._rotation_at(time_law_progress("quintic", (_times(t) - t0) / (t1 - t0)))


def _clamped_spline_velocities(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Knot velocities ``(k, 3)`` of the C2 cubic spline with zero end velocities."""
    k = t.shape[0]
    v = np.zeros_like(p)
    if k == 2:
        return v
    h = np.diff(t)
    n = k - 2  # unknown inner velocities; C2 continuity at each inner knot
    a = np.zeros((n, n))
    rhs = np.zeros((n, 3))
    for j in range(n):
        i = j + 1
        a[j, j] = 2.0 * (h[i - 1] + h[i])
        if j > 0:
            a[j, j - 1] = h[i]
        if j < n - 1:
            a[j, j + 1] = h[i - 1]
        rhs[j] = 3.0 * (h[i - 1] / h[i] * (p[i + 1] - p[i]) + h[i] / h[i - 1] * (p[i] - p[i - 1]))
    v[1:-1] = np.linalg.solve(a, rhs)
    return v


TRAJECTORIES: dict[str, type] = {"circle": Circle, "line": Line, "via_points": ViaPoints}


def make_trajectory(kind: str, **params: Any) -> Trajectory:
    """Build a trajectory from its kind name (:data:`TRAJECTORIES`) and keyword parameters.

    Raises:
        ValueError: unknown ``kind``, unknown or missing parameter names, or invalid values.

    >>> c = make_trajectory("circle", centre=(0, 0, 2), radius=1.0, period=10.0)
    >>> c.position(np.array([0.0])).round(12).tolist()
    [[1.0, 0.0, 2.0]]
    """
    if kind not in TRAJECTORIES:
        raise ValueError(
            f"kind: unknown trajectory {kind!r}; expected one of {tuple(TRAJECTORIES)}"
        )
    cls = TRAJECTORIES[kind]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(params) - set(fields))
    if unknown:
        raise ValueError(f"{kind}: unknown parameter(s) {unknown}; expected some of {list(fields)}")
    missing = [
        name
        for name, f in fields.items()
        if name not in params
        and f.default is dataclasses.MISSING
        and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ValueError(f"{kind}: missing parameter(s) {missing}")
    return cls(**params)
