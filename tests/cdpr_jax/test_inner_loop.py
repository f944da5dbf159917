"""Inner-loop laws as objects: model inversion, the P law in closed loop, the velocity law,
the registry, the default gains, and the engine's use of the law objects."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cdpr_jax as cj
from cdpr_jax import settings as settings_module
from cdpr_jax.control.actuator import actuator_rest_length, actuator_step
from cdpr_jax.control.laws import (
    GAIN_OPTIONS,
    LAWS,
    LawInputs,
    ModelInversion,
    Proportional,
    Velocity,
    default_gains,
    inner_law,
    model_inversion_order,
    register_law,
)
from tests.helpers import ROBOTS

LAWS_MODULE = "cdpr_jax.control.laws"
L0 = jnp.array([9.48, 9.1, 0.5, 12.0])
V0 = jnp.array([0.0, 0.3, -0.2, 1.5])
U = jnp.array([0.1, 0.05, 0.2, 1.0])


def _inputs(l0c, l0m, vm, u, t, t_measure, end):
    return LawInputs(l0c, l0m, vm, u, jnp.asarray(t), jnp.asarray(t_measure), jnp.asarray(end))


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
    order = ModelInversion().order(_inputs(L0, L0, jnp.zeros(4), U, 0.002, 0.0, 0.007))
    np.testing.assert_array_equal(order, jnp.zeros(4))


def test_model_inversion_horizon_runs_from_the_start_of_the_period():
    # The law's horizon is end - t (from the instant the order starts acting), whatever the
    # measurement instant: from the actuator's state at t, its order held for end - t brings
    # the rest length to l0c at end (the actuator's closed form).
    t_measure, t, end = 0.005, 0.008, 0.015
    l0c = L0 + jnp.array([2e-3, -1e-3, 5e-4, 3e-3])
    order = ModelInversion().order(_inputs(l0c, L0, V0, U, t, t_measure, end))
    reached = actuator_rest_length(L0, V0, order, U, end - t)
    np.testing.assert_allclose(np.asarray(reached), np.asarray(l0c), rtol=0, atol=1e-12)
    wrong = actuator_rest_length(L0, V0, order, U, end - t_measure)
    assert np.max(np.abs(np.asarray(wrong - l0c))) > 1e-5  # the horizon matters here


def _simulate_proportional(law, measure_every, l0c_of_t, steps, dt1=0.005, dt2=0.001):
    """Python loop of a P law object on the first-order actuator (exact measurements).

    The two small functions are jitted only to keep the loop fast (eager dispatch of the
    per-step ops would take seconds); the loop itself is plain Python.
    """
    per_outer = round(dt1 / dt2)
    look_ahead = 2
    u = jnp.full(2, 0.1)
    order_of = jax.jit(lambda law, l0c, l0m, v: law.order(_inputs(l0c, l0m, v, u, 0, 0, dt1)))
    step = jax.jit(actuator_step)
    l0, v = jnp.array([9.5, 9.4]), jnp.zeros(2)
    l0m = l0
    orders = []
    for i in range(steps):
        if measure_every == "inner" or i % per_outer == 0:
            l0m = l0
        l0c = jnp.asarray(l0c_of_t(dt1 * (i // per_outer + look_ahead)))
        order = order_of(law, l0c, l0m, v)
        l0, v = step(l0, v, order, u, dt2)
        orders.append(np.asarray(order))
    return np.array(orders), np.asarray(l0)


@pytest.mark.parametrize(
    ("measure_every", "gain", "tol"),
    [("outer", None, 1e-4), ("inner", None, 1e-5), ("outer", 10.0, 1e-6)],
)
def test_proportional_law_converges_to_constant_command(measure_every, gain, tol):
    paper = cj.ControllerSettings()
    law = Proportional.default(paper) if gain is None else Proportional(jnp.asarray(gain))
    target = np.array([9.51, 9.38])
    orders, l0 = _simulate_proportional(law, measure_every, lambda t: target, 3000)
    assert np.max(np.abs(orders[0])) > 0.1  # a real transient ...
    np.testing.assert_allclose(orders[-50:], 0.0, atol=tol)  # ... that settles to 0
    np.testing.assert_allclose(l0, target, atol=tol / 10)


def test_proportional_law_tracks_a_ramp_with_constant_order():
    speed = np.array([0.02, -0.05])
    orders, _ = _simulate_proportional(
        Proportional(jnp.asarray(10.0)), "outer", lambda t: np.array([9.5, 9.4]) + speed * t, 3000
    )
    # On a ramp command the order settles to the ramp speed, a constant.
    np.testing.assert_allclose(orders[-50:], np.broadcast_to(speed, (50, 2)), rtol=1e-6)


def test_velocity_law_returns_vc_when_measured_velocity_matches():
    l0m = jnp.array([9.0, 9.0, 9.0])
    l0c = l0m + jnp.array([0.1, -0.2, 0.0]) * 0.01
    t_measure, t, end = 0.005, 0.007, 0.015
    vc = (l0c - l0m) / (end - t_measure)  # covers the measured error by the aim
    np.testing.assert_allclose(vc, [0.1, -0.2, 0.0], rtol=1e-11, atol=1e-15)
    for gain in (3.0, 0.0):
        order = Velocity(jnp.asarray(gain)).order(_inputs(l0c, l0m, vc, U[:3], t, t_measure, end))
        np.testing.assert_allclose(order, vc, rtol=1e-14, atol=1e-15)
    at_rest = Velocity(jnp.asarray(1.0)).order(
        _inputs(l0c, l0m, jnp.zeros(3), U[:3], t, t_measure, end)
    )
    np.testing.assert_allclose(at_rest, 2.0 * vc, rtol=1e-14, atol=1e-15)


def test_proportional_order_on_jax_and_numpy():
    law = Proportional(10.0)
    args = (np.array([1.02, 0.99]), np.array([1.0, 1.0]), np.zeros(2), 0.1, 0.0, 0.0, 0.01)
    np.testing.assert_allclose(law.order(LawInputs(*args)), [0.2, -0.1], rtol=1e-12)
    # arithmetic only: on NumPy inputs (the NumPy baseline) it stays NumPy
    assert isinstance(law.order(LawInputs(*args)), np.ndarray)


def test_registry_is_the_one_list_of_law_names():
    # the built-in laws first (a test elsewhere registers one more)
    assert tuple(LAWS)[:3] == ("proportional", "velocity", "model_inversion")
    assert LAWS["proportional"] is Proportional and LAWS["velocity"] is Velocity
    assert LAWS["model_inversion"] is ModelInversion
    assert set(settings_module.LAW_NAMES) == set(LAWS)
    for name, cls in LAWS.items():
        assert cls.name == name
        assert set(cls.options) <= set(GAIN_OPTIONS)
    with pytest.raises(ValueError, match="law: 'velocity' is already registered"):
        register_law("velocity")(Velocity)
    with pytest.raises(ValueError, match="law"):
        cj.ControlLaws(law="pid")


def test_the_schema_names_the_built_in_laws():
    """The config schema's law names (no JAX import there) are the registered laws: the
    built-in ones, and those registered before the schema was imported."""
    from typing import get_args

    from experiments._schema import ControllerConfig

    built_in = {name for name, cls in LAWS.items() if cls.__module__ == LAWS_MODULE}
    names = set(get_args(ControllerConfig.model_fields["law"].annotation))
    assert built_in <= names <= set(LAWS)


def test_default_gains_are_the_classes_defaults():
    paper = cj.ControllerSettings()
    assert default_gains(paper) == (pytest.approx(100.0), 1.0)
    other = cj.ControllerSettings.build(dt1=0.01, dt2=0.001, duration=1.0, look_ahead=4)
    assert default_gains(other) == (pytest.approx(25.0), 1.0)
    assert float(Proportional.default(other).gain) == default_gains(other)[0]
    assert float(inner_law(other).gain) == default_gains(other)[0]
    velocity = other.replace(law="velocity")
    assert float(inner_law(velocity, (7.0, 3.0)).gain) == 3.0
    assert inner_law(other.replace(law="model_inversion"), (7.0, 3.0)) == ModelInversion()
    assert inner_law(other, (7.0, 3.0)).option_values() == {"proportional_gain": 7.0}


@pytest.mark.parametrize(
    ("law", "gains", "name"),
    [
        ("proportional", (0.0, 1.0), "proportional_gain"),
        ("proportional", (-1.0, 1.0), "proportional_gain"),
        ("proportional", (float("nan"), 1.0), "proportional_gain"),
        ("velocity", (100.0, -0.5), "velocity_gain"),
        ("velocity", (100.0, float("inf")), "velocity_gain"),
        ("velocity", (100.0,), "gains"),
    ],
)
def test_invalid_gains_are_refused(law, gains, name):
    with pytest.raises(ValueError, match=name):
        inner_law(cj.ControllerSettings.build(law=law), gains)


@pytest.mark.parametrize("name", ["proportional", "velocity", "model_inversion"])
def test_laws_are_pytrees_traced_and_differentiable(name):
    law = inner_law(cj.ControllerSettings.build(law=name))
    inputs = _inputs(L0 + 1e-3, L0, V0, U, 0.001, 0.0, 0.01)
    eager = law.order(inputs)
    traced = jax.jit(lambda law, inputs: law.order(inputs))(law, inputs)
    np.testing.assert_allclose(traced, eager, rtol=1e-14, atol=1e-14)
    # a batch of laws (per-sample gains, with the per-sample inputs) under vmap
    batch = jax.tree_util.tree_map(lambda g: jnp.stack([g, 2.0 * g]), law)
    inputs2 = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), inputs)
    orders = jax.vmap(lambda law, inputs: law.order(inputs))(batch, inputs2)
    np.testing.assert_allclose(orders[0], eager, rtol=1e-14, atol=1e-14)
    assert orders.shape == (2, 4)
    if law.options:  # the order is affine in the P and velocity gains: the derivative exact

        def order_at(g):
            return law.with_options(dict.fromkeys(law.options, g)).order(inputs)

        d = jax.jacfwd(order_at)(jnp.asarray(2.0))
        np.testing.assert_allclose(d, order_at(1.0) - order_at(0.0), rtol=1e-12, atol=1e-15)


# one compile of the simulator each: the second one runs with the slow tests
@pytest.mark.parametrize("measure_every", ["inner", pytest.param("outer", marks=pytest.mark.slow)])
def test_engine_model_inversion_reaches_the_command_at_its_target(measure_every):
    # cj.simulate with the model-inversion law: at every period where the measurement is
    # taken (every one for "inner", the first of each high-level period for "outer"), the
    # order, held from the actuator's state at t for end - t, brings the rest length to l0c
    # at the target time end = (k + look_ahead) dt1; at the other periods of "outer" the law
    # got the held measurement with the same horizon.
    robot = cj.load_robot(ROBOTS / "cogiro_paper.yaml")
    circle = cj.Circle(centre=(0.0, 0.0, 2.0), radius=1.0, period=10.0, time_law="quintic")
    settings = cj.ControllerSettings.build(
        duration=0.01, law="model_inversion", measure_every=measure_every
    )
    res = cj.simulate(robot, circle, settings)
    outs, schedule = res.outputs, res.schedule
    dt1, dt2, ratio = settings.timing.dt1, settings.timing.dt2, settings.timing.ratio
    u = np.full(robot.n_cables, settings.actuator.time_constant)
    checked = 0
    for l in range(settings.timing.n_inner):
        k, t = l // ratio, l * dt2
        end = float(schedule.target_time[k])
        l0c = np.asarray(schedule.l0c[k])
        assert end == pytest.approx((k + settings.laws.look_ahead) * dt1)
        l0_t, v_t = outs.start.l0[l], outs.start.velocity[l]  # the actuator's state at t
        if measure_every == "inner" or l % ratio == 0:
            reached = actuator_rest_length(l0_t, v_t, outs.order[l], u, end - t)
            np.testing.assert_allclose(np.asarray(reached), l0c, rtol=0, atol=1e-12)
            checked += 1
        else:
            held = outs.start.l0m_held[l], outs.start.vm_held[l]
            expected = model_inversion_order(l0c, *held, u, end - t)
            np.testing.assert_allclose(outs.order[l], expected, rtol=1e-13, atol=1e-15)
    assert checked == (settings.timing.n_inner if measure_every == "inner" else 2)
