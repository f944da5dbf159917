"""Inner-loop velocity laws: the order sent to each actuator, held over one inner period dt2.

The paper (section 5) gives two laws and leaves their gains open; a third law inverts the
actuator model. Each law is a small frozen dataclass registered as a JAX pytree whose fields
are its gains (traced: per-sample values in a batch, differentiable), with one method,
``order(inputs)``, giving the ``(m,)`` velocity order from what the law may know
(:class:`LawInputs`). :data:`LAWS` maps each law's name (the ``law`` option of
``ControlLaws``) to its class: it is the one list of law names. The engine picks the class
from the (static) settings and calls ``order``; the velocity limit is applied by the caller
(:func:`cdpr_jax.control.actuator.clip_order`).

A new law is one class::

    @register_law("my_law")
    @dataclasses.dataclass(frozen=True)
    class MyLaw(InnerLaw):
        gain: float

        @classmethod
        def default(cls, settings):
            return cls(gain=1.0)

        def order(self, inputs):
            return self.gain * (inputs.l0c - inputs.l0m)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from cdpr_jax.control.actuator import x_plus_expm1_neg
from cdpr_jax.settings import LAW_NAMES

__all__ = [
    "GAIN_OPTIONS",
    "LAWS",
    "InnerLaw",
    "LawInputs",
    "ModelInversion",
    "Proportional",
    "Velocity",
    "default_gains",
    "inner_law",
    "model_inversion_order",
    "register_law",
]

# The option names of the inner-loop gains, in the order of a study's `gains` tuple
# (Kp 1/s of "proportional", kp - of "velocity").
GAIN_OPTIONS = ("proportional_gain", "velocity_gain")


class LawInputs(NamedTuple):
    """What an inner law may know at the start ``t`` of the inner period [t, t + dt2].

    Per cable ``(m,)`` unless noted:

    l0c: m, the rest-length command in force (of the high-level period k).
    l0m: m, the measured rest length (taken at ``t_measure``).
    vm: m/s, the measured actuator velocity (taken at ``t_measure``).
    time_constant: s, the actuators' first-order time constant U.
    t: s (scalar), the start of the period: the instant the order starts acting.
    t_measure: s (scalar), the instant of the measurement: ``k dt1`` when the measurement is
        taken every high-level period (``measure_every="outer"``), ``t`` when every inner one.
    end: s (scalar), the instant the command aims at: the target time ``(k + look_ahead) dt1``
        (``target="target_time"``) or the next command's ``(k + 1) dt1``
        (``target="next_command"``).
    """

    l0c: Array
    l0m: Array
    vm: Array
    time_constant: Array
    t: Array
    t_measure: Array
    end: Array


LAWS: dict[str, type[InnerLaw]] = {}


class InnerLaw:
    """Base of the inner laws (subclass it with a frozen dataclass, see :func:`register_law`).

    A law defines ``order(inputs: LawInputs) -> (m,) m/s`` and the classmethod
    ``default(settings)`` (the law with its default gains for a ``ControllerSettings``).
    ``options`` maps the option name of each gain (the name a config and a tuning variable
    use) to the field that holds it; ``check`` raises ValueError naming the option for gains
    out of range (on concrete values: the fields may be traced inside a program).
    """

    name: ClassVar[str]
    options: ClassVar[Mapping[str, str]] = {}

    @classmethod
    def default(cls, settings) -> InnerLaw:
        raise NotImplementedError(f"{cls.__name__}.default")

    def order(self, inputs: LawInputs) -> Array:
        raise NotImplementedError(f"{type(self).__name__}.order")

    def check(self) -> None:
        """Raise ValueError, naming the option, for a gain out of range (none here)."""

    def with_options(self, values: Mapping[str, Any]) -> InnerLaw:
        """A copy with the gains named in `values` (option names) set; other names (the other
        laws' gains, other variables) are ignored. The values may be traced."""
        mine = {field: values[name] for name, field in self.options.items() if name in values}
        return dataclasses.replace(self, **mine) if mine else self

    def option_values(self) -> dict[str, Any]:
        """The law's gains by option name."""
        return {name: getattr(self, field) for name, field in self.options.items()}


def register_law(name: str) -> Callable[[type], type]:
    """Class decorator: register a frozen-dataclass `InnerLaw` under `name` in :data:`LAWS`
    (so that ``ControlLaws(law=name)`` selects it) and as a JAX pytree whose leaves are its
    fields (the gains). A name is registered once (ValueError otherwise)."""

    def register(cls: type) -> type:
        if name in LAWS:
            raise ValueError(f"law: {name!r} is already registered ({LAWS[name].__name__})")
        if not (dataclasses.is_dataclass(cls) and issubclass(cls, InnerLaw)):
            raise TypeError(f"law {name!r}: need a dataclass subclass of InnerLaw, got {cls}")
        cls.name = name
        jax.tree_util.register_dataclass(cls)
        LAWS[name] = cls
        if name not in LAW_NAMES:
            LAW_NAMES.append(name)  # `ControlLaws(law=name)` accepts it
        return cls

    return register


def _finite_at_least(option: str, value, low: float, strict: bool) -> None:
    v = float(value)
    ok = math.isfinite(v) and (v > low if strict else v >= low)
    if not ok:
        raise ValueError(f"{option}: must be finite and {'>' if strict else '>='} {low}, got {v}")


@register_law("proportional")
@dataclasses.dataclass(frozen=True)
class Proportional(InnerLaw):
    """The paper's P law (section 5 example): ``order = Kp (l0c - l0m)``.

    gain: ``Kp`` 1/s (> 0). Default ``1 / (look_ahead dt1)`` (100 1/s for the paper's
    ``dt1 = 5 ms``, ``look_ahead = 2``): the order then equals the mean velocity that closes
    the current error in the time the high level looks ahead, and since a P loop on a
    first-order actuator follows a ramp of speed ``v`` with a lag of ``v / Kp`` in length,
    i.e. ``look_ahead dt1`` in time, that lag is what the look-ahead of the command
    compensates. With ``U = 0.1 s`` the loop is stable but lightly damped (continuous-limit
    damping ratio ``1 / (2 sqrt(Kp U)) = 0.16``).
    """

    gain: ArrayLike

    options: ClassVar[Mapping[str, str]] = {"proportional_gain": "gain"}

    @classmethod
    def default(cls, settings) -> Proportional:
        return cls(gain=1.0 / (settings.laws.look_ahead * settings.timing.dt1))

    def check(self) -> None:
        _finite_at_least("proportional_gain", self.gain, 0.0, strict=True)

    def order(self, inputs: LawInputs) -> Array:
        # arithmetic only: the NumPy baseline calls it on NumPy arrays
        return self.gain * (inputs.l0c - inputs.l0m)


@register_law("velocity")
@dataclasses.dataclass(frozen=True)
class Velocity(InnerLaw):
    """The paper's velocity law (section 5, first law): ``order = Vc + kp (Vc - vm)``, with
    the high-level velocity ``Vc = (l0c - l0m) / (end - t_measure)`` that covers the measured
    error in the time from the measurement to the aim.

    gain: ``kp`` (-, >= 0). Default 1: the actuator velocity then approaches ``Vc`` with the
    apparent time constant ``U / (1 + kp)`` (half of ``U``), far from the discrete stability
    limit ``kp < (1 + a) / (1 - a)``, ``a = exp(-dt2/U)`` (199 for ``dt2/U = 0.01``).
    """

    gain: ArrayLike

    options: ClassVar[Mapping[str, str]] = {"velocity_gain": "gain"}

    @classmethod
    def default(cls, settings) -> Velocity:
        del settings
        return cls(gain=1.0)

    def check(self) -> None:
        _finite_at_least("velocity_gain", self.gain, 0.0, strict=False)

    def order(self, inputs: LawInputs) -> Array:
        # arithmetic only: the NumPy baseline calls it on NumPy arrays
        vc = (inputs.l0c - inputs.l0m) / (inputs.end - inputs.t_measure)
        return vc + self.gain * (vc - inputs.vm)


@register_law("model_inversion")
@dataclasses.dataclass(frozen=True)
class ModelInversion(InnerLaw):
    """The constant order that, by the first-order actuator model started from the measured
    state ``(l0m, vm)``, brings the rest length to ``l0c`` at ``end`` (no gain).

    The horizon is ``end - t``, from the start of the period (the instant the order starts
    acting) to the aim, not ``end - t_measure``: the order is held from ``t`` on, and the
    actuator moves under it only from ``t``. From the actuator's state at ``t`` this order,
    held for ``end - t``, brings the rest length to ``l0c`` at ``end`` (the actuator's closed
    form, to round-off). The law takes the measurement ``(l0m, vm)`` as that state: exact
    where the measurement is taken at ``t`` (every period with ``measure_every="inner"``, the
    first period of each high-level period with ``"outer"``); at the other periods of
    ``"outer"`` it is the measurement held from ``k dt1``, used as it is (not extrapolated to
    ``t``). (The horizon ``end - t_measure`` would there repeat the order of the measurement
    instant, constant over the high-level period.)
    """

    @classmethod
    def default(cls, settings) -> ModelInversion:
        del settings
        return cls()

    def order(self, inputs: LawInputs) -> Array:
        return model_inversion_order(
            inputs.l0c, inputs.l0m, inputs.vm, inputs.time_constant, inputs.end - inputs.t
        )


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
    a short horizon asks for very large orders (combine with ``clip_order``).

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


def default_gains(settings) -> tuple[float, float]:
    """The default gains ``(Kp 1/s, kp -)`` (the order of :data:`GAIN_OPTIONS`): those of
    ``Proportional.default`` and ``Velocity.default`` for a ``ControllerSettings``."""
    return (
        float(Proportional.default(settings).gain),
        float(Velocity.default(settings).gain),
    )


def inner_law(settings, gains: tuple[float, float] | None = None) -> InnerLaw:
    """The law object of ``settings.laws.law``: its defaults (``default(settings)``), with
    the gains of ``gains`` ``(Kp 1/s, kp -)`` (:data:`GAIN_OPTIONS`) it has, checked
    (ValueError naming the option). Its gains are float64 scalar arrays (the engine's
    per-sample values; ``jax.tree_util.tree_map(float, law)`` for Python floats)."""
    law = LAWS[settings.laws.law].default(settings)
    if gains is not None:
        if len(gains) != len(GAIN_OPTIONS):
            raise ValueError(f"gains: need {GAIN_OPTIONS}, got {gains!r}")
        law = law.with_options({n: float(g) for n, g in zip(GAIN_OPTIONS, gains, strict=True)})
    law.check()
    return jax.tree_util.tree_map(lambda g: jnp.asarray(float(g)), law)
