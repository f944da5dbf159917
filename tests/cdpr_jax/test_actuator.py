"""First-order actuator model: closed form vs numerical integration, exact chaining."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cdpr_jax.control.actuator import (
    actuator_rest_length,
    actuator_step,
    actuator_velocity,
    clip_order,
    make_actuator_params,
)

L0 = np.array([9.48, 9.1, 0.5, 12.0])
V0 = np.array([0.0, 0.3, -0.2, 1.5])
ORDER = np.array([0.1, -0.4, 0.0, 1.5])
U = np.array([0.1, 0.05, 0.2, 1.0])


def _integrate(l0, v0, order, u, s):
    """Reference: dV/dt = (Vc - V)/U, dl0/dt = V with DOP853 at rtol 1e-13."""

    def rhs(_, y):
        m = l0.shape[0]
        v = y[m:]
        return np.concatenate([v, (order - v) / u])

    sol = solve_ivp(
        rhs, (0.0, s), np.concatenate([l0, v0]), method="DOP853", rtol=1e-13, atol=1e-15
    )
    assert sol.success
    m = l0.shape[0]
    return sol.y[:m, -1], sol.y[m:, -1]


@pytest.mark.parametrize("s", [1e-4, 1e-3, 0.05, 0.37])
def test_closed_form_matches_integration(s):
    l0_ref, v_ref = _integrate(L0, V0, ORDER, U, s)
    l0_new, v_new = actuator_step(L0, V0, ORDER, U, s)
    np.testing.assert_allclose(np.asarray(l0_new), l0_ref, rtol=0, atol=1e-12, err_msg="l0")
    np.testing.assert_allclose(np.asarray(v_new), v_ref, rtol=0, atol=1e-12, err_msg="V")


def test_functions_agree_with_step():
    s = 0.003
    l0_new, v_new = actuator_step(L0, V0, ORDER, U, s)
    np.testing.assert_array_equal(l0_new, actuator_rest_length(L0, V0, ORDER, U, s))
    np.testing.assert_array_equal(v_new, actuator_velocity(V0, ORDER, U, s))


def test_zero_time_is_identity():
    l0_new, v_new = actuator_step(L0, V0, ORDER, U, 0.0)
    np.testing.assert_array_equal(l0_new, L0)
    np.testing.assert_array_equal(v_new, V0)


def test_two_half_steps_equal_one_step():
    s = 0.001
    l_half, v_half = actuator_step(L0, V0, ORDER, U, s / 2)
    l_two, v_two = actuator_step(l_half, v_half, ORDER, U, s / 2)
    l_one, v_one = actuator_step(L0, V0, ORDER, U, s)
    np.testing.assert_allclose(l_two, l_one, rtol=0, atol=1e-14, err_msg="l0")
    np.testing.assert_allclose(v_two, v_one, rtol=0, atol=1e-15, err_msg="V")


def test_small_s_over_u_keeps_relative_accuracy():
    # Displacement over a tiny step from rest: exactly Vc (s - U (1 - exp(-s/U))) ~ Vc s^2/2U.
    s, u, vc = 1e-9, 0.1, 1.0
    d = actuator_rest_length(0.0, 0.0, vc, u, s)
    x = s / u
    exact = vc * u * (x**2 / 2 - x**3 / 6 + x**4 / 24)
    assert abs(float(d) - exact) <= 1e-9 * exact + 1e-30


def test_per_cable_time_and_broadcast():
    s = jnp.array([0.0, 0.001, 0.002, 0.003])
    l0_new = actuator_rest_length(L0, V0, ORDER, U, s)
    for i in range(4):
        assert float(l0_new[i]) == pytest.approx(
            float(actuator_rest_length(L0[i], V0[i], ORDER[i], U[i], float(s[i]))), abs=1e-15
        )


def test_clip_order():
    order = jnp.array([-3.0, -0.5, 0.0, 0.5, 3.0])
    np.testing.assert_array_equal(clip_order(order, 1.0), [-1.0, -0.5, 0.0, 0.5, 1.0])
    np.testing.assert_array_equal(clip_order(order, jnp.inf), order)
    per_cable = clip_order(order, jnp.array([1.0, 0.1, 1.0, 0.2, jnp.inf]))
    np.testing.assert_array_equal(per_cable, [-1.0, -0.1, 0.0, 0.2, 3.0])


def test_make_actuator_params_broadcasts_and_validates():
    p = make_actuator_params(0.1, 8)
    assert p.time_constant.shape == (8,) and p.time_constant.dtype == jnp.float64
    assert np.all(np.isinf(p.v_max))
    p = make_actuator_params([0.1, 0.2], 2, v_max=[1.0, 2.0])
    np.testing.assert_array_equal(p.v_max, [1.0, 2.0])
    with pytest.raises(ValueError, match="time_constant"):
        make_actuator_params(-0.1, 8)
    with pytest.raises(ValueError, match="time_constant"):
        make_actuator_params(0.0, 8)
    with pytest.raises(ValueError, match="time_constant"):
        make_actuator_params(np.inf, 8)
    with pytest.raises(ValueError, match="time_constant"):
        make_actuator_params([0.1, 0.2, 0.3], 8)
    with pytest.raises(ValueError, match="v_max"):
        make_actuator_params(0.1, 8, v_max=0.0)
    with pytest.raises(ValueError, match="m:"):
        make_actuator_params(0.1, 0)


def test_x_plus_expm1_neg_against_multiprecision():
    import mpmath

    from cdpr_jax.control.actuator import x_plus_expm1_neg

    xs = np.array([0.0, 1e-12, 1e-6, 1e-3, 0.01, 0.3, 0.4999, 0.5, 0.7, 2.0, 50.0, 1e5])
    got = np.asarray(x_plus_expm1_neg(jnp.asarray(xs)))
    with mpmath.workdps(40):
        ref = np.array([float(x + mpmath.expm1(-mpmath.mpf(float(x)))) for x in xs])
    np.testing.assert_allclose(got, ref, rtol=2e-15, atol=0)
