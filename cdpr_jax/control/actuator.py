"""First-order velocity model of the cable actuators (paper, section 5).

Each cable's winch is modelled by its velocity ``V = d l0 / dt`` (m/s) answering a velocity
order ``Vc`` held constant over an inner period with a first-order lag of time constant ``U``
(s):

    V(t0 + s)  = Vc + (V0 - Vc) exp(-s / U)
    l0(t0 + s) = l0 + Vc s + (V0 - Vc) U (1 - exp(-s / U))

so the rest length is known in closed form inside every inner period and no ODE solver is
needed. The formulas are evaluated in regrouped forms (``-expm1(-s/U)`` for
``1 - exp(-s/U)``, and :func:`x_plus_expm1_neg` for ``s/U - 1 + exp(-s/U)``) that keep full
relative accuracy when ``s << U`` (the paper's ``dt2 / U = 0.01``).

All functions are pure ``jax.numpy`` and broadcast elementwise: the usual shapes are ``(m,)``
per cable for ``l0``, ``v0``, ``order`` and ``time_constant``, and a scalar ``s``. Validation of
the time constants (``U > 0``) is done once, on concrete values, by
:func:`make_actuator_params`; the functions themselves never check (they may be traced).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike


class ActuatorParams(NamedTuple):
    """Per-cable actuator parameters (a pytree; may be traced or vmapped).

    Attributes:
        time_constant: ``(m,)`` s, first-order time constant ``U`` of each actuator (> 0).
        v_max: ``(m,)`` m/s, limit on the magnitude of the velocity *order* (``inf``: none).
    """

    time_constant: Array
    v_max: Array


def make_actuator_params(
    time_constant: ArrayLike, m: int, v_max: ArrayLike = np.inf
) -> ActuatorParams:
    """Validate and broadcast actuator parameters to ``m`` cables.

    Args:
        time_constant: scalar or ``(m,)`` s, must be finite and > 0.
        m: number of cables (static).
        v_max: scalar or ``(m,)`` m/s, must be > 0 (``inf`` allowed: no limit).

    Raises:
        ValueError: naming ``time_constant`` or ``v_max`` when a value is out of range or the
            shape does not broadcast to ``(m,)``.

    >>> p = make_actuator_params(0.1, 8)
    >>> p.time_constant.shape
    (8,)
    """
    if not isinstance(m, int | np.integer) or m < 1:
        raise ValueError(f"m: expected a positive integer number of cables, got {m!r}")
    out = []
    for name, value in (("time_constant", time_constant), ("v_max", v_max)):
        arr = np.asarray(value, dtype=np.float64)
        try:
            arr = np.broadcast_to(arr, (m,)).copy()
        except ValueError:
            raise ValueError(f"{name}: shape {arr.shape} does not broadcast to ({m},)") from None
        if np.any(np.isnan(arr)) or np.any(arr <= 0.0):
            raise ValueError(f"{name}: must be > 0 for every cable, got {arr.tolist()}")
        if name == "time_constant" and not np.all(np.isfinite(arr)):
            raise ValueError(f"time_constant: must be finite, got {arr.tolist()}")
        out.append(jnp.asarray(arr))
    return ActuatorParams(time_constant=out[0], v_max=out[1])


def clip_order(order: ArrayLike, v_max: ArrayLike) -> Array:
    """Limit the velocity order to ``[-v_max, v_max]`` (m/s).

    The limit applies to the *order* ``Vc`` sent to the actuator, not to the actuator velocity
    itself: since ``V(t)`` moves monotonically from ``V0`` towards ``Vc``, ``|V| <= v_max``
    then holds inside every period as soon as it holds at the start. ``v_max`` may be ``inf``.

    Args:
        order: ``(m,)`` m/s.
        v_max: scalar or ``(m,)`` m/s, > 0 (validated by :func:`make_actuator_params`).

    Returns:
        ``(m,)`` m/s, the clipped order.
    """
    v_max = jnp.asarray(v_max)
    return jnp.clip(order, -v_max, v_max)


def actuator_velocity(
    v0: ArrayLike, order: ArrayLike, time_constant: ArrayLike, s: ArrayLike
) -> Array:
    """Actuator velocity ``V(t0 + s) = Vc + (V0 - Vc) exp(-s/U)`` (m/s).

    Args:
        v0: ``(m,)`` m/s, velocity at the start ``t0`` of the period.
        order: ``(m,)`` m/s, velocity order ``Vc`` held over the period.
        time_constant: ``(m,)`` s, ``U > 0``.
        s: scalar or ``(m,)`` s, time since ``t0`` (``s >= 0``).

    Returns:
        ``(m,)`` m/s.
    """
    x = jnp.asarray(s) / time_constant
    # V0 e^-x + Vc (1 - e^-x): exact at s = 0 and free of cancellation for small s/U.
    return v0 * jnp.exp(-x) - jnp.asarray(order) * jnp.expm1(-x)


def actuator_rest_length(
    l0: ArrayLike, v0: ArrayLike, order: ArrayLike, time_constant: ArrayLike, s: ArrayLike
) -> Array:
    """Rest length ``l0(t0 + s) = l0 + Vc s + (V0 - Vc) U (1 - exp(-s/U))`` (m).

    Args:
        l0: ``(m,)`` m, rest length at ``t0``.
        v0: ``(m,)`` m/s, actuator velocity at ``t0``.
        order: ``(m,)`` m/s, velocity order ``Vc`` held over the period.
        time_constant: ``(m,)`` s, ``U > 0``.
        s: scalar or ``(m,)`` s, time since ``t0``.

    Returns:
        ``(m,)`` m.

    >>> import jax.numpy as jnp
    >>> float(actuator_rest_length(1.0, 0.0, 0.1, 0.1, 0.0))
    1.0
    """
    u = jnp.asarray(time_constant)
    x = jnp.asarray(s) / u
    # Same formula regrouped as l0 + U (V0 g(x) + Vc phi(x)), g = 1 - e^-x, phi = x - g: the
    # displacement due to Vc, ~ Vc s^2 / 2U for s << U, keeps its relative accuracy.
    return l0 + u * (v0 * (-jnp.expm1(-x)) + jnp.asarray(order) * x_plus_expm1_neg(x))


def x_plus_expm1_neg(x: ArrayLike) -> Array:
    """``phi(x) = x - 1 + exp(-x) = x + expm1(-x)`` for ``x >= 0``, accurate for small x.

    ``U phi(s/U)`` is the distance covered in ``s`` from rest under a unit order. The direct
    form loses ``~log10(2/x)`` digits to cancellation as ``x -> 0`` (``phi ~ x^2/2``); below
    ``x = 0.5`` the alternating Taylor series ``sum_{n>=2} (-x)^n / n!`` truncated after
    ``n = 17`` is used instead (truncation < 1e-19 relative there).
    """
    x = jnp.asarray(x)
    xs = jnp.minimum(x, 0.5)  # keeps the unused series branch finite (and its gradient)
    nested = jnp.ones_like(xs)
    for n in range(17, 2, -1):  # Horner: phi = x^2/2 (1 - x/3 (1 - x/4 (... (1 - x/17))))
        nested = 1.0 - xs / n * nested
    series = 0.5 * xs * xs * nested
    return jnp.where(x < 0.5, series, x + jnp.expm1(-x))


def actuator_step(
    l0: ArrayLike, v0: ArrayLike, order: ArrayLike, time_constant: ArrayLike, s: ArrayLike
) -> tuple[Array, Array]:
    """Advance the actuator state ``(l0, V)`` by ``s`` seconds under a constant order.

    Exact for the first-order model, so two steps of ``s/2`` equal one step of ``s`` up to
    rounding.

    Args:
        l0: ``(m,)`` m; v0: ``(m,)`` m/s; order: ``(m,)`` m/s; time_constant: ``(m,)`` s;
        s: scalar or ``(m,)`` s.

    Returns:
        ``(l0_new (m,) m, v_new (m,) m/s)``.
    """
    return (
        actuator_rest_length(l0, v0, order, time_constant, s),
        actuator_velocity(v0, order, time_constant, s),
    )
