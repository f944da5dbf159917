import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cdpr_jax as cj
from tests.helpers import ROBOTS, optimal

qp = jax.jit(cj.solve_tension_qp, static_argnames="linalg")


def brute_force_qp(w, b, lo, hi):
    """Enumerate every active set (free / at lower / at upper) and keep the KKT point."""
    n, m = w.shape
    best = None
    for pattern in itertools.product((0, 1, 2), repeat=m):
        p = np.array(pattern)
        if np.any((p == 2) & ~np.isfinite(hi)):
            continue
        free = p == 0
        fixed = np.where(p == 1, lo, np.where(p == 2, hi, 0.0))
        wf = w[:, free]
        rhs = b - w[:, ~free] @ fixed[~free]
        if wf.shape[1] == 0:
            if np.linalg.norm(rhs) > 1e-9:
                continue
            lam = np.linalg.lstsq(w.T, -np.zeros(m), rcond=None)[0]
        else:
            # tau_F = W_F^T lam, W_F W_F^T lam = rhs
            if np.linalg.matrix_rank(wf) < n:
                continue
            lam = np.linalg.lstsq(wf.T, np.linalg.lstsq(wf, rhs, rcond=None)[0], rcond=None)[0]
        tau = fixed.copy()
        tau[free] = wf.T @ lam
        if np.linalg.norm(w @ tau - b) > 1e-9 * (1 + np.linalg.norm(b)):
            continue
        s = w.T @ lam  # multipliers of the bounds: s - tau
        if np.any(tau[free] < lo[free] - 1e-12) or np.any(tau[free] > hi[free] + 1e-12):
            continue
        if np.any(s[p == 1] > lo[p == 1] + 1e-12) or np.any(s[p == 2] < hi[p == 2] - 1e-12):
            continue
        best = tau
        break
    return best


def _cases(rng, n_cases, robot="ipanema3.yaml"):
    """Random poses of a fully constrained robot, where the bounds can redistribute tension."""
    robot = cj.load_robot(ROBOTS / robot)
    for _ in range(n_cases):
        pose = cj.make_pose(
            rng.uniform([-2, -1.5, 0.8], [2, 1.5, 2.0]),
            cj.rotation_from_vector(jnp.asarray(rng.uniform(-0.2, 0.2, 3))),
        )
        w = np.asarray(cj.wrench_matrix(robot, pose))
        b = -np.asarray(cj.gravity_wrench(robot, pose))
        yield w, b


def test_matches_brute_force_kkt_with_active_bounds(rng):
    """Both linear algebras (LAPACK's, the unrolled one) against the enumerated KKT point."""
    n_active = 0
    for w, b in _cases(rng, 6):
        # IPAnema 3's unbounded minimum-norm tensions are partly negative: tau >= 0 is active
        free = np.linalg.lstsq(w, b, rcond=None)[0]
        assert free.min() < 0
        bounds = [(0.0, np.inf), (20.0, np.inf), (0.0, 450.0), (10.0, 500.0), (0.0, 100.0)]
        for lo_v, hi_v in bounds:
            lo = np.full(8, lo_v)
            hi = np.full(8, hi_v)
            ref = brute_force_qp(w, b, lo, hi)
            for linalg in ("lapack", "unrolled"):
                sol = qp(
                    jnp.asarray(w), jnp.asarray(b), jnp.asarray(lo), jnp.asarray(hi), linalg=linalg
                )
                if ref is None:
                    assert not bool(sol.feasible), linalg
                    continue
                assert bool(sol.feasible), linalg
                np.testing.assert_allclose(
                    np.asarray(sol.tensions), ref, atol=1e-10, rtol=0, err_msg=linalg
                )
            if ref is None:
                continue
            n_active += int(np.sum(np.isclose(ref, lo) | np.isclose(ref, hi)))
    assert n_active > 0, "the cases must exercise active bounds"


@pytest.mark.parametrize("linalg", ["lapack", "unrolled"])
def test_infeasible_bounds_are_flagged(rng, linalg):
    w, b = next(_cases(rng, 1, "cogiro.yaml"))
    # 1 N for 893 N
    sol = qp(jnp.asarray(w), jnp.asarray(b), jnp.zeros(8), jnp.full(8, 1.0), linalg=linalg)
    assert not bool(sol.feasible)


def test_unrolled_linear_algebra_gives_the_lapack_tensions(rng):
    """The LAPACK-free variant (Cholesky, refined normal equations) against LAPACK's (LU,
    SVD polish) on the paper's robot over its workspace, with the tension level active."""
    robot = cj.load_robot(ROBOTS / "cogiro_paper.yaml")
    n = 32
    pos = rng.uniform([-1.0, -0.7, 1.5], [1.0, 0.7, 2.5], (n, 3))
    rot = jax.vmap(cj.rotation_from_vector)(jnp.asarray(rng.uniform(-0.05, 0.05, (n, 3))))
    poses = cj.Pose(jnp.asarray(pos), rot)
    active = 0
    for lo in (0.0, 0.37):
        sols = {
            linalg: jax.vmap(lambda p, la=linalg: cj.optimal_tensions(robot, p, lo, linalg=la))(
                poses
            )
            for linalg in ("lapack", "unrolled")
        }
        a, u = sols["lapack"], sols["unrolled"]
        np.testing.assert_array_equal(np.asarray(a.feasible), np.asarray(u.feasible))
        ok = np.asarray(a.feasible)
        assert ok.sum() >= 8
        np.testing.assert_allclose(
            np.asarray(u.tensions)[ok], np.asarray(a.tensions)[ok], rtol=0, atol=1e-13
        )
        active += int(np.sum(np.asarray(a.tensions)[ok] <= lo + 1e-12)) if lo > 0 else 0
    assert active > 0  # the tension level is active somewhere
    with pytest.raises(ValueError, match="linalg"):
        cj.optimal_tensions(robot, cj.make_pose([0.0, 0.0, 2.0]), linalg="qr")


def test_paper_home_tensions_and_rest_length_command():
    robot = cj.load_robot(ROBOTS / "cogiro_paper.yaml")
    pose = cj.make_pose([0.0, 0.0, 2.0])
    sol = optimal(robot, pose)
    t = np.asarray(sol.tensions)
    # robots.md: between 0.37 and 0.42 N, mean 0.409 N
    assert bool(sol.feasible) and t.min() > 0.37 and t.max() < 0.43
    assert t.mean() == pytest.approx(0.409, abs=5e-4)
    l0 = cj.rest_length_command(robot, pose, sol.tensions)
    eq = cj.solve_equilibrium(robot, l0, pose)
    np.testing.assert_allclose(eq.position, pose.position, atol=1e-12)
    np.testing.assert_allclose(eq.tensions, t, atol=1e-12)


def test_vmaps_over_poses():
    robot = cj.load_robot(ROBOTS / "cogiro_paper.yaml")
    pos = jnp.array([[0.0, 0.0, 2.0], [1.0, 0.0, 2.0], [0.0, 1.0, 2.0]])
    poses = cj.Pose(pos, jnp.broadcast_to(jnp.eye(3), (3, 3, 3)))
    sols = jax.vmap(optimal, in_axes=(None, 0))(robot, poses)
    assert sols.tensions.shape == (3, 8) and bool(jnp.all(sols.feasible))


@pytest.mark.parametrize("n", [1, 3, 4, 9])
def test_tensions_along_in_chunks_equals_one_batch(monkeypatch, n):
    """`tensions_along` (the schedule's and the config checks' one compiled program, in
    chunks whose last is filled up with its last pose) gives the tensions, feasibility and
    iterations of one vmapped call over all the poses, to the last bit (a pose outside the
    workspace among them); the residual |W tau - b|, a norm, may differ in its last bit with
    the shape of the batch (seen on the infeasible pose)."""
    from cdpr_jax.control import schedule

    monkeypatch.setattr(schedule, "TENSION_CHUNK", 4)
    robot = cj.load_robot("configs/robots/cogiro_paper.yaml")
    rng = np.random.default_rng(7)
    pos = np.array([0.0, 0.0, 2.0]) + rng.uniform(-0.5, 0.5, size=(n, 3))
    pos[n // 2, 0] = 9.0  # outside the static workspace
    rot = np.stack([np.asarray(cj.rotation_from_vector(v)) for v in rng.uniform(-0.1, 0.1, (n, 3))])
    got = schedule.tensions_along(robot, pos, rot, 0.0, np.inf)
    want = schedule._tensions_jit(
        robot, jnp.asarray(pos), jnp.asarray(rot), jnp.asarray(0.0), jnp.asarray(np.inf)
    )
    assert not got.feasible[n // 2] and got.tensions.shape == (n, robot.n_cables)
    for name in ("tensions", "feasible", "iterations"):
        np.testing.assert_array_equal(getattr(got, name), np.asarray(getattr(want, name)))
    np.testing.assert_allclose(got.residual, np.asarray(want.residual), rtol=4e-16, atol=0)
    with pytest.raises(ValueError, match="at least one pose"):
        schedule.tensions_along(robot, pos[:0], rot[:0], 0.0, np.inf)


def test_the_default_bounds_are_the_robots_rating():
    """CoGiRo's cables are rated 5,000 N: near the top of its frame the minimum-norm
    tensions need 15 kN, which the default bounds (the rating) refuse; without an upper
    bound they are feasible."""
    robot = cj.load_robot(ROBOTS / "cogiro.yaml")
    pose = cj.make_pose([0.0, 0.0, 4.8])
    rated = cj.optimal_tensions(robot, pose)
    free = cj.optimal_tensions(robot, pose, 0.0, float("inf"))
    assert bool(free.feasible) and float(free.tensions.max()) > 15_000.0
    assert not bool(rated.feasible) and float(rated.tensions.max()) <= 5000.0
    assert np.array_equal(robot.tension_max, np.full(8, 5000.0))
