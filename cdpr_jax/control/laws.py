"""Inner-loop velocity laws: the order sent to each actuator, held over one inner period dt2.

The paper (section 5) gives two laws and leaves their gains open; a third law inverts the
actuator model. Each law is a small pure function of ``jax.numpy`` arrays (all ``(m,)`` per
cable unless noted); :data:`INNER_LAWS` maps the (static) law name to it and
:func:`inner_order` dispatches on :class:`InnerLoopParams` ``.law`` in Python, so the choice
of law is never traced.

Laws (``l0c``: rest-length command of the high-level loop, m; ``l0m``: measured rest length,
m; ``vm``: measured actuator velocity, m/s; ``T``: time to target, s):

- ``"proportional"`` (paper, section 5 example): ``order = Kp (l0c - l0m)``.
- ``"velocity"`` (paper, section 5, first law): ``order = Vc + kp (Vc - vm)`` with the
  high-level velocity ``Vc = (l0c - l0m) / T`` (:func:`high_level_velocity`).
- ``"model_inversion"``: the constant order that, by the first-order actuator model started
  from ``(l0m, vm)``, brings the rest length exactly to ``l0c`` after ``T`` seconds.

Whether ``l0m`` is measured at every inner period or only at the high-level instants
``k dt1`` is the caller's business; :class:`InnerLoopParams` ``.measure_every`` records the
choice (``"inner"`` or ``"outer"``) and the law functions just take ``l0m``. The velocity ``vm``
is the true actuator velocity unless the caller perturbs it (the measurement-error models of
``_uncertainty`` act on the rest length only).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from cdpr_jax.control.actuator import x_plus_expm1_neg

LAW_NAMES = ("proportional", "velocity", "model_inversion")
MEASURE_EVERY = ("inner", "outer")
TARGETS = ("target_time", "next_command")

# Default proportional gain: 1 / (look_ahead * dt1) with the paper's dt1 = 0.005 s and
# look_ahead = 2 (the high level commands the pose at (k+2) dt1). See InnerLoopParams.
_PAPER_DT1 = 0.005
_PAPER_LOOK_AHEAD = 2


@dataclasses.dataclass(frozen=True)
class InnerLoopParams:
    """Configuration of the inner loop (static: a hashable Python value, not traced).

    Attributes:
        law: one of :data:`LAW_NAMES`.
        proportional_gain: ``Kp`` [1/s] of the ``"proportional"`` law. Default 100 1/s =
            ``1 / (look_ahead * dt1)`` for the paper's ``dt1 = 5 ms`` and ``look_ahead = 2``:
            the order then equals the mean velocity that closes the current error in the time
            the high level looks ahead, and since a P loop on a first-order actuator follows a
            ramp of speed ``v`` with a lag of ``v / Kp`` in length, i.e. ``look_ahead * dt1``
            in time, that lag is what the look-ahead of the command compensates. With
            ``U = 0.1 s`` the loop is stable but lightly damped (continuous-limit damping
            ratio ``1 / (2 sqrt(Kp U)) = 0.16``; sampled with ``l0m`` held over ``dt1 = 5 ms``
            the error contracts by about 0.98 per outer period, so a step settles to 1e-5 in
            about 3 s). Use :meth:`for_timing` for other ``dt1``.
        velocity_gain: ``kp`` [-] of the ``"velocity"`` law (>= 0). Default 1: the actuator
            velocity then approaches ``Vc`` with the apparent time constant ``U / (1 + kp)``
            (half of ``U``), far from the discrete stability limit
            ``kp < (1 + a) / (1 - a)``, ``a = exp(-dt2/U)`` (199 for ``dt2/U = 0.01``).
        target: how the caller computes the time ``T`` to target used by ``"velocity"`` and
            ``"model_inversion"`` (see :func:`time_to_target`): ``"target_time"`` = time left
            until the pose time the command was computed for (``(k + look_ahead) dt1``);
            ``"next_command"`` = time left until the next high-level command arrives.
        measure_every: ``"outer"`` (paper: ``l0m`` measured at ``k dt1`` and held for the
            whole outer period) or ``"inner"`` (``l0m`` measured at every inner period).
        look_ahead: integer number of outer periods between the high level's measurement
            instant ``k dt1`` and the pose time it commands (paper: 2).
    """

    law: str = "proportional"
    proportional_gain: float = 1.0 / (_PAPER_LOOK_AHEAD * _PAPER_DT1)
    velocity_gain: float = 1.0
    target: str = "target_time"
    measure_every: str = "outer"
    look_ahead: int = _PAPER_LOOK_AHEAD

    def __post_init__(self) -> None:
        _check_choice("law", self.law, LAW_NAMES)
        _check_choice("target", self.target, TARGETS)
        _check_choice("measure_every", self.measure_every, MEASURE_EVERY)
        kp_big = float(self.proportional_gain)
        if not (kp_big > 0.0 and kp_big < float("inf")):
            raise ValueError(
                f"proportional_gain: must be finite and > 0 [1/s], got {self.proportional_gain}"
            )
        kp_small = float(self.velocity_gain)
        if not (kp_small >= 0.0 and kp_small < float("inf")):
            raise ValueError(f"velocity_gain: must be finite and >= 0, got {self.velocity_gain}")
        if isinstance(self.look_ahead, bool) or not isinstance(self.look_ahead, int):
            raise ValueError(f"look_ahead: must be an int, got {self.look_ahead!r}")
        if self.look_ahead < 1:
            raise ValueError(f"look_ahead: must be >= 1, got {self.look_ahead}")
        object.__setattr__(self, "proportional_gain", kp_big)
        object.__setattr__(self, "velocity_gain", kp_small)

    @classmethod
    def for_timing(cls, dt1: float, look_ahead: int = _PAPER_LOOK_AHEAD, **kwargs):
        """Parameters with ``proportional_gain = 1 / (look_ahead * dt1)`` (dt1 in s, > 0)."""
        if not float(dt1) > 0.0:
            raise ValueError(f"dt1: must be > 0 [s], got {dt1}")
        return cls(
            proportional_gain=1.0 / (look_ahead * float(dt1)), look_ahead=look_ahead, **kwargs
        )


def _check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name}: unknown value {value!r}; expected one of {allowed}")


def proportional_order(l0c: ArrayLike, l0m: ArrayLike, gain: ArrayLike) -> Array:
    """Paper's P law ``order = Kp (l0c - l0m)``.

    Args:
        l0c: ``(m,)`` m, rest-length command. l0m: ``(m,)`` m, measured rest length.
        gain: scalar or ``(m,)`` 1/s, ``Kp``.

    Returns:
        ``(m,)`` m/s.
    """
    return jnp.asarray(gain) * (jnp.asarray(l0c) - l0m)


def high_level_velocity(l0c: ArrayLike, l0m: ArrayLike, time_to_target: ArrayLike) -> Array:
    """Velocity ``Vc = (l0c - l0m) / T`` that covers the error in the time ``T`` (> 0).

    ``l0m`` and ``T`` must refer to the same instant: the measurement instant (``k dt1`` when
    ``measure_every="outer"``, the current inner instant when ``"inner"``).

    Args:
        l0c: ``(m,)`` m. l0m: ``(m,)`` m. time_to_target: scalar or ``(m,)`` s, > 0.

    Returns:
        ``(m,)`` m/s.
    """
    return (jnp.asarray(l0c) - l0m) / time_to_target


def velocity_order(vc: ArrayLike, vm: ArrayLike, gain: ArrayLike) -> Array:
    """Paper's velocity law ``order = Vc + kp (Vc - Vm)``.

    Args:
        vc: ``(m,)`` m/s, velocity from the high-level loop. vm: ``(m,)`` m/s, measured
            actuator velocity. gain: scalar or ``(m,)``, ``kp`` [-].

    Returns:
        ``(m,)`` m/s; equals ``vc`` when ``vm == vc``.
    """
    vc = jnp.asarray(vc)
    return vc + jnp.asarray(gain) * (vc - vm)


def model_inversion_order(
    l0c: ArrayLike,
    l0m: ArrayLike,
    vm: ArrayLike,
    time_constant: ArrayLike,
    time_to_target: ArrayLike,
) -> Array:
    """Constant order ``Vc`` that brings ``l0`` from ``l0m`` to ``l0c`` in exactly ``T`` s.

    Solves ``l0c = l0m + Vc T + (vm - Vc) U (1 - exp(-T/U))`` for ``Vc``:

        Vc = (l0c - l0m - vm U (1 - exp(-T/U))) / (U phi(T/U)),  phi(x) = x - 1 + exp(-x),

    with ``1 - exp(-x)`` as ``-expm1(-x)`` and ``phi`` by a series for small ``x``, so that
    ``T << U`` keeps full relative accuracy. Note ``U phi(T/U) ~ T^2 / (2U)`` for ``T << U``:
    a short horizon asks for very large orders (combine with :func:`clip_order`).

    Args:
        l0c: ``(m,)`` m, target rest length. l0m: ``(m,)`` m, current (measured) rest length.
        vm: ``(m,)`` m/s, current (measured) actuator velocity.
        time_constant: ``(m,)`` s, ``U > 0``. time_to_target: scalar or ``(m,)`` s, ``T > 0``.

    Returns:
        ``(m,)`` m/s.
    """
    u = jnp.asarray(time_constant)
    t = jnp.asarray(time_to_target)
    x = t / u
    reach_of_v0 = u * (-jnp.expm1(-x))  # distance per unit initial velocity, m/(m/s)
    reach_of_order = u * x_plus_expm1_neg(x)  # distance per unit order, m/(m/s)
    return (jnp.asarray(l0c) - l0m - vm * reach_of_v0) / reach_of_order


def time_to_target(
    params: InnerLoopParams,
    t_measure: ArrayLike,
    t_target: ArrayLike,
    t_next_command: ArrayLike,
) -> Array:
    """Time ``T`` (s) used by the ``"velocity"`` and ``"model_inversion"`` laws.

    Args:
        params: selects ``params.target``.
        t_measure: s, instant of the measurement ``l0m`` the law uses (``k dt1`` or the
            current inner instant, per ``params.measure_every``).
        t_target: s, the pose time the active command was computed for.
        t_next_command: s, the instant the next high-level command replaces it.

    Returns:
        ``t_target - t_measure`` for ``"target_time"``, ``t_next_command - t_measure`` for
        ``"next_command"``; the caller must keep it > 0.
    """
    end = t_target if params.target == "target_time" else t_next_command
    return jnp.asarray(end) - t_measure


def _proportional(params, l0c, l0m, vm, time_constant, time_to_target):
    del vm, time_constant, time_to_target
    return proportional_order(l0c, l0m, params.proportional_gain)


def _velocity(params, l0c, l0m, vm, time_constant, time_to_target):
    del time_constant
    vc = high_level_velocity(l0c, l0m, time_to_target)
    return velocity_order(vc, vm, params.velocity_gain)


def _model_inversion(params, l0c, l0m, vm, time_constant, time_to_target):
    del params
    return model_inversion_order(l0c, l0m, vm, time_constant, time_to_target)


INNER_LAWS: dict[str, Callable[..., Array]] = {
    "proportional": _proportional,
    "velocity": _velocity,
    "model_inversion": _model_inversion,
}


def inner_order(
    params: InnerLoopParams,
    l0c: ArrayLike,
    l0m: ArrayLike,
    vm: ArrayLike,
    time_constant: ArrayLike,
    time_to_target: ArrayLike,
) -> Array:
    """Velocity order ``(m,)`` m/s of the law ``params.law`` (dispatch in Python, static).

    Every law receives the same inputs and ignores those it does not use: ``l0c`` ``(m,)`` m,
    ``l0m`` ``(m,)`` m, ``vm`` ``(m,)`` m/s, ``time_constant`` ``(m,)`` s and
    ``time_to_target`` scalar or ``(m,)`` s (> 0; see :func:`time_to_target`). No velocity
    limit is applied here (see :func:`clip_order`).

    >>> import jax.numpy as jnp
    >>> p = InnerLoopParams(law="proportional", proportional_gain=10.0)
    >>> float(inner_order(p, jnp.array([1.01]), jnp.array([1.0]), 0.0, 0.1, 0.01)[0])
    0.1...
    """
    return INNER_LAWS[params.law](params, l0c, l0m, vm, time_constant, time_to_target)
