"""Inner-loop velocity laws: model inversion, the P law in closed loop, the velocity law."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cdpr_jax.control.actuator import actuator_rest_length, actuator_step
from cdpr_jax.control.laws import (
    INNER_LAWS,
    LAW_NAMES,
    InnerLoopParams,
    high_level_velocity,
    inner_order,
    model_inversion_order,
    proportional_order,
    time_to_target,
    velocity_order,
)

L0 = jnp.array([9.48, 9.1, 0.5, 12.0])
V0 = jnp.array([0.0, 0.3, -0.2, 1.5])
U = jnp.array([0.1, 0.05, 0.2, 1.0])


@pytest.mark.parametrize("t_target", [1e-6, 1e-3, 0.01, 0.1, 0.7, 5.0])
def test_model_inversion_reaches_command_at_target_time(t_target):
    l0c = L0 + jnp.array([1e-3, -2e-3, 5e-4, 0.0]) * min(1.0, t_target / 1e-2)
    order = model_inversion_order(l0c, L0, V0, U, t_target)
    reached = actuator_rest_length(L0, V0, order, U, t_target)
    np.testing.assert_allclose(np.asarray(reached), np.asarray(l0c), rtol=0, atol=1e-12)


def test_model_inversion_is_consistent_with_stepping():
    # Holding the inverted order over ten inner steps lands on l0c as well.
    l0c = L0 + 0.01
    t_target, n = 0.01, 10
    order = model_inversion_order(l0c, L0, V0, U, t_target)
    l0, v = L0, V0
    for _ in range(n):
        l0, v = actuator_step(l0, v, order, U, t_target / n)
    np.testing.assert_allclose(np.asarray(l0), np.asarray(l0c), rtol=0, atol=1e-12)


def test_model_inversion_at_rest_and_on_target_is_zero():
    order = model_inversion_order(L0, L0, jnp.zeros(4), U, 0.005)
    np.testing.assert_array_equal(order, jnp.zeros(4))


def _simulate_proportional(params, l0c_of_t, steps, dt1=0.005, dt2=0.001):
    """Python loop of the law on the first-order actuator (exact measurements).

    The two small functions are jitted only to keep the loop fast (eager dispatch of the
    per-step ops would take seconds); the loop itself is plain Python.
    """
    per_outer = round(dt1 / dt2)
    law = jax.jit(lambda *args: inner_order(params, *args))
    step = jax.jit(actuator_step)
    u = jnp.full(2, 0.1)
    l0, v = jnp.array([9.5, 9.4]), jnp.zeros(2)
    l0m = l0
    orders = []
    for i in range(steps):
        if params.measure_every == "inner" or i % per_outer == 0:
            l0m = l0
        l0c = jnp.asarray(l0c_of_t(dt1 * (i // per_outer + params.look_ahead)))
        order = law(l0c, l0m, v, u, dt1)
        l0, v = step(l0, v, order, u, dt2)
        orders.append(np.asarray(order))
    return np.array(orders), np.asarray(l0)


@pytest.mark.parametrize(
    ("measure_every", "gain", "tol"),
    [("outer", None, 1e-4), ("inner", None, 1e-5), ("outer", 10.0, 1e-6)],
)
def test_proportional_law_converges_to_constant_command(measure_every, gain, tol):
    kwargs = {} if gain is None else {"proportional_gain": gain}  # None: the default Kp
    params = InnerLoopParams(law="proportional", measure_every=measure_every, **kwargs)
    target = np.array([9.51, 9.38])
    orders, l0 = _simulate_proportional(params, lambda t: target, 3000)
    assert np.max(np.abs(orders[0])) > 0.1  # a real transient ...
    np.testing.assert_allclose(orders[-50:], 0.0, atol=tol)  # ... that settles to 0
    np.testing.assert_allclose(l0, target, atol=tol / 10)


def test_proportional_law_tracks_a_ramp_with_constant_order():
    params = InnerLoopParams(law="proportional", proportional_gain=10.0, measure_every="outer")
    speed = np.array([0.02, -0.05])
    orders, _ = _simulate_proportional(params, lambda t: np.array([9.5, 9.4]) + speed * t, 3000)
    # On a ramp command the order settles to the ramp speed, a constant.
    np.testing.assert_allclose(orders[-50:], np.broadcast_to(speed, (50, 2)), rtol=1e-6)


def test_velocity_law_returns_vc_when_measured_velocity_matches():
    vc = jnp.array([0.1, -0.2, 0.0])
    np.testing.assert_array_equal(velocity_order(vc, vc, 3.0), vc)
    np.testing.assert_allclose(velocity_order(vc, jnp.zeros(3), 1.0), 2.0 * vc)
    params = InnerLoopParams(law="velocity", velocity_gain=2.0)
    l0m = jnp.array([9.0, 9.0, 9.0])
    l0c = l0m + vc * 0.01
    vc_law = high_level_velocity(l0c, l0m, 0.01)
    np.testing.assert_allclose(vc_law, vc, rtol=1e-12, atol=1e-15)
    order = inner_order(params, l0c, l0m, vc_law, U[:3], 0.01)
    np.testing.assert_allclose(order, vc_law, rtol=0, atol=1e-15)


def test_proportional_order_and_registry():
    assert set(INNER_LAWS) == set(LAW_NAMES)
    np.testing.assert_allclose(
        proportional_order(jnp.array([1.02, 0.99]), jnp.array([1.0, 1.0]), 10.0),
        [0.2, -0.1],
        rtol=1e-12,
    )


def test_time_to_target_choices():
    p = InnerLoopParams(target="target_time")
    assert float(time_to_target(p, 0.005, 0.015, 0.010)) == pytest.approx(0.010)
    p = InnerLoopParams(target="next_command")
    assert float(time_to_target(p, 0.005, 0.015, 0.010)) == pytest.approx(0.005)


def test_default_gain_and_for_timing():
    p = InnerLoopParams()
    assert p.law == "proportional" and p.measure_every == "outer" and p.look_ahead == 2
    assert p.proportional_gain == pytest.approx(100.0)
    assert InnerLoopParams.for_timing(0.01, look_ahead=4).proportional_gain == pytest.approx(25.0)
    hash(p)  # static configuration: hashable
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.law = "velocity"


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"law": "pid"}, "law"),
        ({"proportional_gain": 0.0}, "proportional_gain"),
        ({"proportional_gain": -1.0}, "proportional_gain"),
        ({"proportional_gain": float("nan")}, "proportional_gain"),
        ({"velocity_gain": -0.5}, "velocity_gain"),
        ({"target": "later"}, "target"),
        ({"measure_every": "sometimes"}, "measure_every"),
        ({"look_ahead": 0}, "look_ahead"),
        ({"look_ahead": 1.5}, "look_ahead"),
    ],
)
def test_invalid_parameters_are_refused(kwargs, name):
    with pytest.raises(ValueError, match=name):
        InnerLoopParams(**kwargs)


def test_for_timing_refuses_bad_dt1():
    with pytest.raises(ValueError, match="dt1"):
        InnerLoopParams.for_timing(0.0)


@pytest.mark.parametrize("law", LAW_NAMES)
def test_laws_trace_with_static_params(law):
    # InnerLoopParams is hashable, so it can be a static argument; the inputs are traced.
    params = InnerLoopParams(law=law)
    args = (L0 + 1e-3, L0, V0, U, jnp.asarray(0.01))
    eager = inner_order(params, *args)
    traced = jax.jit(inner_order, static_argnums=0)(params, *args)
    np.testing.assert_allclose(traced, eager, rtol=1e-14, atol=1e-14)
