import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import cdpr_jax as cj
from cdpr_jax.physics.statics import apply_increment
from tests.helpers import ROBOTS, random_suspended_robot, reference_cases, robot_of_case, solve


def _start(case, key="X0"):
    x = jnp.asarray(case[key])
    return cj.make_pose(x[:3], cj.rotation_from_vector(x[3:]))


def _check_reference(case, eq):
    b_world = np.asarray(eq.position) + np.asarray(case["b"]) @ np.asarray(eq.rotation).T
    assert bool(eq.converged), case["name"]
    np.testing.assert_allclose(b_world, np.asarray(case["B"]), atol=1e-8, err_msg="attachment")
    np.testing.assert_allclose(eq.tensions, case["tau"], atol=1e-7, err_msg="tensions")
    np.testing.assert_array_equal(np.asarray(eq.taut), np.asarray(case["taut"], bool))
    assert float(eq.residual) < 1e-9
    np.testing.assert_allclose(float(eq.min_stiffness_eig), case["stiffness_min_eig"], rtol=1e-8)


# Cases whose stored equilibrium lies in the basin of attraction of X0 (a platform released at
# X0 settles there). For '6-cable A' and '8-cable A' the stored solution is a different, flipped
# equilibrium (rotation of about 2.9 rad from X0) reached by an undamped Newton jump; a
# quasi-static release from X0 settles in another stable equilibrium: see the test below.
BASIN_CASES = ["6-cable B", "8-cable B (slack)", "8-cable C (CoGiRo geometry, random l0)"]
FAR_CASES = ["6-cable A", "8-cable A"]


@pytest.mark.parametrize("name", BASIN_CASES)
def test_reference_cases_from_x0(name):
    case = next(c for c in reference_cases() if c["name"] == name)
    eq = solve(robot_of_case(case), jnp.asarray(case["l0"]), _start(case))
    _check_reference(case, eq)


@pytest.mark.parametrize("name", FAR_CASES)
def test_far_reference_cases(name, rng):
    """The stored equilibrium is reproduced from inside its basin (X perturbed by 2 cm /
    0.05 rad); from X0 the solver returns the stable equilibrium that gradient flow from X0
    reaches (an independent explicit-Euler integration of dX/dt = -grad E)."""
    case = next(c for c in reference_cases() if c["name"] == name)
    robot = robot_of_case(case)
    l0 = jnp.asarray(case["l0"])
    near = _start(case, "X")
    near = apply_increment(
        near, jnp.asarray(rng.uniform(-1, 1, 6) * np.array([0.02] * 3 + [0.05] * 3))
    )
    _check_reference(case, solve(robot, l0, near))

    eq = solve(robot, l0, _start(case))
    assert bool(eq.converged) and bool(eq.stable) and float(eq.residual) < 1e-9
    pose = _start(case)
    step = jax.jit(lambda p: apply_increment(p, 1e-4 * cj.residual(robot, l0, robot.stiffness, p)))
    for _ in range(6000):
        pose = step(pose)
    np.testing.assert_allclose(pose.position, eq.position, atol=1e-5)
    np.testing.assert_allclose(pose.rotation, eq.rotation, atol=1e-5)


def test_analytic_jacobian_matches_jacfwd(rng):
    robot = cj.load_robot(ROBOTS / "cogiro.yaml")
    pose = cj.make_pose([0.2, -0.1, 2.3], cj.rotation_from_vector(jnp.array([0.1, -0.05, 0.2])))
    rho = cj.inverse_kinematics(robot, pose)
    l0 = rho - jnp.array([0.01, -0.003, 0.02, 0.005, -0.001, 0.01, 0.015, 0.008])  # 2 slack
    k = jnp.asarray(rng.uniform(3e4, 6e4, 8))
    terms = cj.static_terms(robot, l0, k, pose)
    assert not bool(jnp.all(terms.taut)) and bool(jnp.any(terms.taut))

    def res(dx):
        return cj.residual(robot, l0, k, apply_increment(pose, dx))

    jac = jax.jacfwd(res)(jnp.zeros(6))
    np.testing.assert_allclose(-jac, terms.hessian, rtol=1e-10, atol=1e-8 * np.abs(jac).max())


def _paper_setup():
    robot = cj.load_robot(ROBOTS / "cogiro_paper.yaml")
    pose = cj.make_pose([0.0, 0.0, 2.0])
    tau = cj.optimal_tensions(robot, pose).tensions
    return robot, pose, cj.rest_length_command(robot, pose, tau)


def test_vmap_over_l0_stiffness_and_start(rng):
    robot, pose, l0 = _paper_setup()
    n = 5
    l0s = l0[None, :] + jnp.asarray(rng.uniform(-2e-4, 2e-4, (n, 8)))
    ks = jnp.asarray(rng.uniform(900, 1100, (n, 8)))
    starts = cj.Pose(
        pose.position[None, :] + jnp.asarray(rng.uniform(-0.01, 0.01, (n, 3))),
        jnp.broadcast_to(jnp.eye(3), (n, 3, 3)),
    )
    batched = jax.vmap(lambda a, k, p: solve(robot, a, p, k))(l0s, ks, starts)
    assert batched.position.shape == (n, 3)
    for i in range(n):
        single = solve(robot, l0s[i], cj.Pose(starts.position[i], starts.rotation[i]), ks[i])
        np.testing.assert_allclose(batched.position[i], single.position, atol=1e-13)
        assert bool(batched.converged[i]) and float(batched.residual[i]) < 1e-10


def test_gradients_match_finite_differences():
    robot, pose, l0 = _paper_setup()

    def height(l0_, k_):
        return solve(robot, l0_, pose, k_).position[2]

    k = robot.stiffness
    g_l0, g_k = jax.grad(height, argnums=(0, 1))(l0, k)
    h = 1e-6
    for i in (0, 3, 6):
        e = jnp.zeros(8).at[i].set(h)
        fd = (height(l0 + e, k) - height(l0 - e, k)) / (2 * h)
        np.testing.assert_allclose(g_l0[i], fd, rtol=1e-5)
        fd_k = (height(l0, k + 1e3 * e) - height(l0, k - 1e3 * e)) / (2e3 * h)
        np.testing.assert_allclose(g_k[i], fd_k, rtol=1e-5)


def test_every_cable_slack_falls_to_the_hanging_equilibrium():
    """Every cable 5 m too long: at pose0 all cables are slack (zero stiffness matrix). The
    damped FK does not divide by the zero curvature: it descends along gravity within its
    trust region until the cables take the load, and returns the equilibrium the platform
    hangs in, more than 5 m lower (this model has no floor: that equilibrium exists). Its
    residual, tensions and stability are those of a true equilibrium. With an iteration
    budget too small to get there, the solver says it did not converge (finite pose)."""
    robot, pose, l0 = _paper_setup()
    long = l0 + 5.0
    rho0 = np.asarray(cj.inverse_kinematics(robot, pose))
    assert (rho0 < np.asarray(long)).all()  # every cable slack at the start
    eq = solve(robot, long, pose)
    assert bool(eq.converged) and bool(eq.stable)
    assert float(eq.position[2]) < float(pose.position[2]) - 5.0
    terms = cj.static_terms(robot, long, robot.stiffness, eq.pose)
    assert float(jnp.linalg.norm(terms.residual)) <= 1e-9
    assert bool((terms.tensions >= 0).all()) and int(terms.taut.sum()) >= 1
    short = cj.solve_equilibrium(robot, long, pose, max_iter=3)
    assert not bool(short.converged)
    assert bool(jnp.isfinite(short.position).all())


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1))
def test_random_robots_return_consistent_equilibria(seed):
    rng = np.random.default_rng(seed)
    robot = random_suspended_robot(rng)
    pose = cj.make_pose(
        rng.uniform([-1, -1, 1.5], [1, 1, 2.5]),
        cj.rotation_from_vector(jnp.asarray(rng.uniform(-0.1, 0.1, 3))),
    )
    sol = cj.optimal_tensions(robot, pose)
    assert bool(sol.feasible)
    l0 = cj.rest_length_command(robot, pose, sol.tensions) + jnp.asarray(
        rng.uniform(-1e-3, 1e-3, 8)
    )
    start = apply_increment(pose, jnp.asarray(rng.uniform(-0.03, 0.03, 6)))
    eq = solve(robot, l0, start)
    if not bool(eq.converged):
        return  # allowed: reported, never a wrong pose (checked below when converged)
    assert float(eq.residual) < 1e-9
    taut = np.asarray(eq.taut)
    rho, t, l0_ = np.asarray(eq.lengths), np.asarray(eq.tensions), np.asarray(l0)
    assert np.all(t >= 0)
    assert np.all(rho[taut] > l0_[taut]) and np.all(t[taut] > 0)
    assert np.all(rho[~taut] <= l0_[~taut]) and np.all(t[~taut] == 0)
    np.testing.assert_allclose(
        t[taut], np.asarray(robot.stiffness)[taut] * (rho - l0_)[taut], rtol=1e-12
    )
    # an independent check of the residual, in NumPy
    w = np.asarray(cj.wrench_matrix(robot, eq.pose))
    g = np.asarray(cj.gravity_wrench(robot, eq.pose))
    assert np.linalg.norm(w @ t + g) < 1e-9


@pytest.mark.parametrize(
    "cut",
    [lambda l0: l0[:6], lambda l0: l0[:1], lambda l0: 5.0, lambda l0: l0[:, None]],
    ids=["6 of 8", "1 of 8", "scalar", "(8, 1)"],
)
def test_rest_lengths_of_another_shape_are_refused(cut):
    """l0 must be one rest length per cable: another shape (one that broadcasts included)
    is refused before the solve, naming l0."""
    robot, pose, l0 = _paper_setup()
    with pytest.raises(ValueError, match=r"^l0: need shape \(8,\)"):
        cj.solve_equilibrium(robot, cut(l0), pose)


def test_stiffness_of_another_shape_is_refused():
    robot, pose, l0 = _paper_setup()
    with pytest.raises(ValueError, match=r"^stiffness: need shape \(8,\)"):
        cj.solve_equilibrium(robot, l0, pose, np.full(3, 1000.0))


def test_nonpositive_rest_lengths_do_not_converge():
    """A rest length <= 0 is no cable: the solve reports converged False (the descent itself
    finds a stationary point of the energy, which is no equilibrium of this robot), where
    the same solve with the positive rest lengths converges."""
    robot, pose, l0 = _paper_setup()
    assert bool(cj.solve_equilibrium(robot, l0, pose).converged)
    rho = cj.inverse_kinematics(robot, pose)
    for bad in (-rho, 0.0 * rho, l0.at[3].set(0.0)):
        eq = cj.solve_equilibrium(robot, bad, pose)
        assert not bool(eq.converged)


@pytest.mark.parametrize(("name", "k", "centre"), [("ipanema1", 1e7, [0.0, 0.0, 1.0])])
def test_stiff_cables_converge_at_the_float64_floor(name, k, centre):
    """Steel-like cables (1e7 N/m on IPAnema 1): no float64 pose has a residual under the
    default 1e-9 N there (the best are some 1e-9 N, a cable length rounded by eps rho moving
    its tension by K eps rho), so the test also accepts the floor RESIDUAL_FLOOR eps
    |K l0| (`residual_tolerance`); started at the commanded equilibrium the solve converges
    where it stays, and the floor is far below 1e-9 N for the paper's robot."""
    from cdpr_jax.engine.step import _newton_fixed
    from cdpr_jax.physics.statics import residual_tolerance

    robot = cj.load_robot(ROBOTS / f"{name}.yaml")
    pose = cj.make_pose(centre)
    tau = cj.optimal_tensions(robot, pose, 50.0, 720.0).tensions
    l0 = cj.rest_length_command(robot, pose, tau, k)
    floor = float(residual_tolerance(0.0, l0, k))
    assert 1e-9 < floor < 1e-7
    eq = cj.solve_equilibrium(robot, l0, pose, k, tol=1e-9, rtol=0.0)
    assert bool(eq.converged) and float(eq.residual) <= floor
    assert float(jnp.linalg.norm(eq.position - pose.position)) < 1e-9
    fk = _newton_fixed(robot, l0, jnp.full(robot.n_cables, k), pose, 2, 1e-9)
    assert bool(fk.converged) and float(fk.residual) <= floor
    paper, paper_pose, paper_l0 = _paper_setup()
    assert float(residual_tolerance(0.0, paper_l0, paper.stiffness)) < 1e-10


def test_the_last_newton_step_does_not_undo_a_converged_descent():
    """IPAnema 1 commanded at (1.9, 1.4, 1.0), outside its workspace: three cables taut
    around a diagonal through the centre of mass, a neutral equilibrium (the stiffness
    matrix singular there). The descent meets the tolerance; the final Newton step, from a
    singular matrix, used to throw the pose off (418 N, converged False); it is now kept
    only where it does not leave a residual above the tolerance and the last iterate's."""
    robot = cj.load_robot(ROBOTS / "ipanema1.yaml")
    pose = cj.make_pose([1.9, 1.4, 1.0])
    tau = cj.optimal_tensions(robot, pose, 50.0, 720.0).tensions
    l0 = cj.rest_length_command(robot, pose, tau)
    eq = cj.solve_equilibrium(robot, l0, pose)
    assert bool(eq.converged) and float(eq.residual) < 1e-9
    res = cj.residual(robot, l0, robot.stiffness, cj.Pose(eq.position, eq.rotation))
    assert float(jnp.linalg.norm(res)) == pytest.approx(float(eq.residual), rel=1e-12)
    again = cj.solve_equilibrium(robot, l0, cj.Pose(eq.position, eq.rotation))
    assert bool(again.converged) and float(again.residual) < 1e-9
    assert float(jnp.linalg.norm(again.position - eq.position)) < 1e-9
