"""The engine's Newton iterations on rows of samples (`newton_rows`) against the readable
per-sample kernel (`_newton_fixed` under `vmap`): taut and slack cables, a stiffness matrix
that is not positive definite, a lost (NaN) sample."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cdpr_jax as cj
from cdpr_jax.engine.step import _newton_fixed
from cdpr_jax.physics.kinematics import Pose, rotation_from_vector
from cdpr_jax.physics.newton_rows import newton_rows
from cdpr_jax.physics.statics import apply_increment
from tests.helpers import ROBOTS

ROBOT = cj.load_robot(ROBOTS / "cogiro_paper.yaml")
TOL = 1e-9


@pytest.fixture(scope="module")
def batch():
    """Warm starts 1e-6 m / 1e-6 rad off the equilibria of rest lengths that leave every
    cable taut (two sets), one cable slack and two slack; then a start where every cable is
    slack (no cable holds the platform: the stiffness matrix is not positive definite) and a
    lost sample (NaN pose)."""
    rng = np.random.default_rng(3)
    start = cj.make_pose([0.1, -0.2, 2.0])
    base = np.asarray(cj.inverse_kinematics(ROBOT, start)) - 0.4e-3
    one_slack = np.eye(8)[1] * 2e-3  # lengthening cable 2 leaves one cable slack
    sets = [base, base * 0 + base - 0.2e-3 * rng.uniform(-1, 1, 8), base + one_slack]
    sets.append(base + one_slack + np.eye(8)[6] * 2e-3)  # two slack
    pos, rot = [], []
    for l0 in sets:
        eq = cj.solve_equilibrium(ROBOT, jnp.asarray(l0), start)
        assert bool(eq.converged) and bool(eq.stable)
        pos.append(np.asarray(eq.position) + rng.normal(0, 1e-6, 3))
        rot.append(
            np.asarray(rotation_from_vector(jnp.asarray(rng.normal(0, 1e-6, 3))) @ eq.rotation)
        )
    sets += [base + 0.05, base]
    pos += [np.asarray(start.position), np.full(3, np.nan)]
    rot += [np.asarray(start.rotation)] * 2
    k = np.asarray(ROBOT.stiffness) * rng.uniform(0.95, 1.05, (6, 8))
    l0 = jnp.asarray(np.stack(sets))
    return l0, jnp.asarray(k), Pose(jnp.asarray(np.stack(pos)), jnp.asarray(np.stack(rot)))


@pytest.mark.parametrize("n_iter", [1, 2])
def test_rows_equal_the_per_sample_kernel(batch, n_iter):
    l0, k, pose = batch
    rows = jax.jit(lambda a, b, p: newton_rows(ROBOT, a, b, p, n_iter, TOL))(l0, k, pose)
    ref = jax.jit(jax.vmap(lambda a, b, p: _newton_fixed(ROBOT, a, b, p, n_iter, TOL)))(l0, k, pose)
    p1, t1, r1, c1, k1 = rows.pose, rows.terms, rows.residual, rows.converged, rows.condition
    p2, t2, r2, c2, k2 = ref.pose, ref.terms, ref.residual, ref.converged, ref.condition
    assert t1.hessian is None
    np.testing.assert_array_equal(c1, c2)
    np.testing.assert_array_equal(t1.taut, t2.taut)
    np.testing.assert_allclose(p1.position, p2.position, rtol=0, atol=1e-13)
    np.testing.assert_allclose(p1.rotation, p2.rotation, rtol=0, atol=1e-13)
    np.testing.assert_allclose(t1.lengths, t2.lengths, rtol=0, atol=1e-13)
    np.testing.assert_allclose(t1.tensions, t2.tensions, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(t1.residual, t2.residual, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(r1, r2, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(k1, k2, rtol=1e-9)
    # the cases the batch was built for
    assert np.asarray(t1.taut).sum(axis=1).tolist()[:4] == [8, 8, 7, 6]
    if n_iter == 2:
        assert bool(c1[:4].all())  # from 1e-6 off, two iterations reach the tolerance
    assert not bool(c1[4]) and np.isinf(float(k1[4]))  # not positive definite: no step
    np.testing.assert_array_equal(p1.position[4], pose.position[4])
    assert not bool(c1[5]) and np.isnan(np.asarray(p1.position[5])).all()
    # the lost sample does not disturb the others: bit for bit the same results without it
    alone = jax.jit(lambda a, b, p: newton_rows(ROBOT, a, b, p, n_iter, TOL))(
        l0[:5], k[:5], Pose(pose.position[:5], pose.rotation[:5])
    )
    np.testing.assert_array_equal(alone.pose.position, p1.position[:5])
    np.testing.assert_array_equal(alone.terms.tensions, t1.tensions[:5])


def test_plain_iterations_in_one_loop_body_are_the_iterations_one_by_one(batch):
    """A run of plain iterations is one `fori_loop` body (fewer kernels to compile); the
    fences between iterations make it the same computation as the iterations written out:
    the same floats as four calls of one iteration, each from the pose the last one left."""
    l0, k, pose = batch
    looped = jax.jit(lambda a, b, p: newton_rows(ROBOT, a, b, p, 4, TOL))(l0, k, pose)

    @jax.jit
    def one_by_one(a, b, p):
        for _ in range(4):
            p = newton_rows(ROBOT, a, b, p, 1, TOL).pose
        return p

    np.testing.assert_array_equal(looped.pose.position, one_by_one(l0, k, pose).position)
    np.testing.assert_array_equal(looped.pose.rotation, one_by_one(l0, k, pose).rotation)


def test_rows_need_an_iteration(batch):
    l0, k, pose = batch
    with pytest.raises(ValueError, match="n_iter"):
        newton_rows(ROBOT, l0, k, pose, 0, TOL)


def test_rows_from_a_predicted_start(batch):
    """With an increment, the iterations start from the pose moved by it (the step's secant
    predictor, `apply_increment`): the same results as the per-sample kernel from the
    predicted pose. Increments of 1e-4 m / 1e-4 rad, one of them zero."""
    l0, k, pose = batch
    inc = np.random.default_rng(5).normal(0, 1e-4, (6, 6))
    inc[0] = 0.0
    inc = jnp.asarray(inc)
    rows = jax.jit(lambda a, b, p, d: newton_rows(ROBOT, a, b, p, 2, TOL, d))(l0, k, pose, inc)
    guess = jax.vmap(apply_increment)(pose, inc)
    ref = jax.jit(jax.vmap(lambda a, b, p: _newton_fixed(ROBOT, a, b, p, 2, TOL)))(l0, k, guess)
    p1, t1, c1 = rows.pose, rows.terms, rows.converged
    p2, t2, c2 = ref.pose, ref.terms, ref.converged
    np.testing.assert_array_equal(c1, c2)
    np.testing.assert_array_equal(t1.taut, t2.taut)
    np.testing.assert_allclose(p1.position, p2.position, rtol=0, atol=1e-13)
    np.testing.assert_allclose(p1.rotation, p2.rotation, rtol=0, atol=1e-13)
    np.testing.assert_allclose(t1.tensions, t2.tensions, rtol=1e-9, atol=1e-9)
    assert bool(c1[:3].all())  # from 1e-4 off, the taut and one-slack cases converge
    # a zero increment is no increment
    plain = jax.jit(lambda a, b, p: newton_rows(ROBOT, a, b, p, 2, TOL))(l0, k, pose)
    np.testing.assert_allclose(p1.position[0], plain.pose.position[0], rtol=0, atol=1e-15)


def test_safeguarded_iteration(batch):
    """The safeguarded iteration of the samples that missed (`safeguarded_rows`): where the
    full Newton step decreases the energy (the four warm starts near their equilibria) it is
    the plain iteration, bit for bit; where every cable is slack (zero curvature, sample 4)
    it does not stall like the plain one (no step without a positive definite matrix) but
    moves the platform down, within the trust region, to lower energy; the lost sample stays
    lost; the reach is the distance from the origin."""
    from cdpr_jax._types import FKSolution
    from cdpr_jax.physics.newton_rows import _energy, safeguarded_rows

    l0, k, pose = batch
    max_step, max_rot = 0.0125, 0.5

    @jax.jit
    def both(a, b, p):
        zero = jnp.zeros(a.shape[0])
        start = newton_rows(ROBOT, a, b, p, 1, TOL)._replace(pose=p, reach=zero)
        safe = safeguarded_rows(ROBOT, a, b, start, TOL, max_step, max_rot, p.position)
        plain = newton_rows(ROBOT, a, b, p, 1, TOL)
        energy = lambda q: _energy(  # noqa: E731
            ROBOT, a.T, b.T, q.position.T, jnp.transpose(q.rotation, (1, 2, 0))
        )
        return safe, plain, energy(p), energy(safe.pose)

    safe, plain, e0, e1 = both(l0, k, pose)
    assert isinstance(safe, FKSolution)
    for i in range(4):
        np.testing.assert_array_equal(safe.pose.position[i], plain.pose.position[i])
        np.testing.assert_array_equal(safe.pose.rotation[i], plain.pose.rotation[i])
        assert bool(safe.converged[i]) == bool(plain.converged[i])
    drop = float(pose.position[4, 2] - safe.pose.position[4, 2])
    assert 0.0 < drop <= max_step * (1 + 1e-12)
    assert float(e1[4]) < float(e0[4])
    np.testing.assert_array_equal(plain.pose.position[4], pose.position[4])  # plain: no step
    moved = np.linalg.norm(np.asarray(safe.pose.position - pose.position), axis=-1)
    np.testing.assert_allclose(np.asarray(safe.reach)[:5], moved[:5], rtol=1e-12, atol=0)
    assert np.isnan(np.asarray(safe.pose.position[5])).all() and not bool(safe.converged[5])


def test_safeguarded_iteration_does_not_depend_on_the_other_rows(batch):
    """The shifted solve and the shorter trials of `safeguarded_rows` run only when some
    sample of the rows needs them (a `lax.cond` on the whole rows): a sample's result must be
    the same, bit for bit, whether its rows hold a sample that needs them (the all-slack
    sample 4, the lost sample 5) or not (each of the four near-equilibrium starts alone, and
    the four together), and the all-slack sample's alone as in the batch."""
    from cdpr_jax.physics.newton_rows import safeguarded_rows

    l0, k, pose = batch
    max_step, max_rot = 0.0125, 0.5

    @jax.jit
    def safe(a, b, p):
        start = newton_rows(ROBOT, a, b, p, 1, TOL)._replace(pose=p, reach=jnp.zeros(a.shape[0]))
        return safeguarded_rows(ROBOT, a, b, start, TOL, max_step, max_rot, p.position)

    def rows(idx):
        idx = np.asarray(idx)
        return safe(l0[idx], k[idx], jax.tree_util.tree_map(lambda x: x[idx], pose))

    whole = rows(range(6))
    four = rows(range(4))
    for i in range(5):
        alone = rows([i])
        for got in [alone] + ([four] if i < 4 else []):
            j = 0 if got is alone else i
            np.testing.assert_array_equal(got.pose.position[j], whole.pose.position[i])
            np.testing.assert_array_equal(got.pose.rotation[j], whole.pose.rotation[i])
            assert bool(got.converged[j]) == bool(whole.converged[i])
    # the all-slack sample did need the shifted solve: it moved (down) where plain Newton cannot
    assert float(pose.position[4, 2] - whole.pose.position[4, 2]) > 0.0
