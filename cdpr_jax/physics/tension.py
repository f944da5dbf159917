"""Tension distribution: the exact minimiser of sum tau^2 under W tau = -w and bounds.

    minimise  sum_i tau_i^2 / 2   subject to   W tau = b,  tau_min <= tau <= tau_max,

with b = -w_gravity. The dual of this strictly convex QP is unconstrained and piecewise
quadratic in the 6 multipliers lambda: tau(lambda) = clip(W^T lambda, tau_min, tau_max) and
the optimality condition is the semismooth equation W tau(lambda) = b. A semismooth Newton
method on the dual (generalised Hessian W D W^T, D the free cables, Armijo backtracking on the
dual function) identifies the optimal active set in a few iterations; once it has, the step
is exact, so the minimiser is found to round-off. When the constraints admit no solution the
dual is unbounded and `feasible` comes back False.

Linear algebra (`linalg`): "lapack" (LAPACK's LU solves, and the polish of the free tensions
by an SVD pseudo-inverse) or "unrolled" (the hand-written Cholesky of `cdpr_jax.physics.linalg` for
the Newton systems, and the polish by the normal equations W_F W_F^T y = r with one step of
iterative refinement): no LAPACK kernel, for use inside the simulator's compiled programs
(batched LAPACK kernels on CPU wait on XLA's intra-op thread pool, and two of them, an SVD
among them, deadlocked a forward-mode program of the step). Where the normal equations are not
positive definite (fewer than six independent free cables) the "unrolled" polish is skipped
and the dual iterate's tensions are kept, as "lapack" does when its polish fails.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cdpr_jax.physics.kinematics import Pose, gravity_wrench, inverse_kinematics, wrench_matrix
from cdpr_jax.physics.linalg import spd_solve
from cdpr_jax.physics.robot import Robot

__all__ = ["TensionSolution", "optimal_tensions", "solve_tension_qp", "rest_length_command"]


class TensionSolution(NamedTuple):
    """tensions (m,) N; feasible (bool); residual |W tau - b| (N); iterations."""

    tensions: jnp.ndarray
    feasible: jnp.ndarray
    residual: jnp.ndarray
    iterations: jnp.ndarray


def _dual(w, b, lo, hi, lam):
    s = w.T @ lam
    t = jnp.clip(s, lo, hi)
    # phi(s) = max_{t in [lo, hi]} (s t - t^2 / 2) = s t - t^2 / 2 at t = clip(s)
    return jnp.sum(s * t - 0.5 * t * t) - jnp.dot(b, lam), t


_STEPS = 2.0 ** -np.arange(40.0)  # NumPy: no JAX computation at import
LINALG = ("lapack", "unrolled")


def _min_norm_normal_equations(w_free, r):
    """Minimum-norm solution of w_free x = r by the normal equations (Cholesky) and one step
    of iterative refinement; ok: the normal matrix was positive definite."""
    gram = w_free @ w_free.T
    y, ok = spd_solve(gram, r)
    x = w_free.T @ y
    dy, _ = spd_solve(gram, r - w_free @ x)
    return x + w_free.T @ dy, ok


def solve_tension_qp(
    w, b, tau_min, tau_max, *, max_iter: int = 60, tol: float = 1e-12, linalg: str = "lapack"
):
    """min |tau|^2 s.t. w tau = b, tau_min <= tau <= tau_max (w (n, m), b (n,)).

    Returns a `TensionSolution`; `feasible` is False when no tau satisfies the constraints
    (to within `tol` relative to |b| + max |tau|). linalg: "lapack" or "unrolled" (no LAPACK
    kernel; see the module docstring).
    """
    if linalg not in LINALG:
        raise ValueError(f"linalg: expected one of {LINALG}, got {linalg!r}")
    if linalg == "lapack":
        solve = jnp.linalg.solve
    else:

        def solve(a, rhs):
            return spd_solve(a, rhs)[0]

    n, m = w.shape
    lo = jnp.broadcast_to(jnp.asarray(tau_min, jnp.float64), (m,))
    hi = jnp.broadcast_to(jnp.asarray(tau_max, jnp.float64), (m,))
    gram = w @ w.T
    reg = 1e-14 * jnp.trace(gram)
    lam0 = solve(gram + reg * jnp.eye(n), b)

    def grad(lam):
        return w @ jnp.clip(w.T @ lam, lo, hi) - b

    def scale(lam):
        return 1.0 + jnp.linalg.norm(b) + jnp.max(jnp.abs(jnp.clip(w.T @ lam, lo, hi)))

    def cond(state):
        lam, it, done = state
        return (it < max_iter) & ~done

    def body(state):
        lam, it, _ = state
        g = grad(lam)
        s = w.T @ lam
        free = ((s > lo) & (s < hi)).astype(w.dtype)
        # Regularised semismooth Newton: the generalised Hessian is singular when fewer than
        # n cables are free; a shift proportional to the gradient keeps the step bounded and
        # vanishes at the solution (superlinear convergence; the polish below makes it exact).
        shift = jnp.minimum(1.0, jnp.linalg.norm(g) / (1.0 + jnp.linalg.norm(b)))
        hess = (w * free[None, :]) @ w.T + (reg + shift * jnp.trace(gram) / m) * jnp.eye(n)
        step = -solve(hess, g)
        f0, _ = _dual(w, b, lo, hi, lam)
        slope = jnp.dot(g, step)

        def value(a):
            return _dual(w, b, lo, hi, lam + a * step)[0]

        vals = jax.vmap(value)(_STEPS)
        ok = vals <= f0 + 1e-4 * _STEPS * slope
        a = jnp.where(jnp.any(ok), jnp.asarray(_STEPS)[jnp.argmax(ok)], _STEPS[-1])
        new = lam + a * step
        done = (jnp.linalg.norm(grad(new)) <= tol * scale(new)) | ~jnp.all(jnp.isfinite(new))
        return new, it + 1, done

    done0 = jnp.linalg.norm(grad(lam0)) <= tol * scale(lam0)
    lam, iters, _ = jax.lax.while_loop(cond, body, (lam0, jnp.asarray(0), done0))
    # Polish on the identified active set: the free tensions are the minimum-norm solution of
    # W_F tau_F = b - W_A tau_A, computed by SVD ("lapack": stable for any rank) or by the
    # refined normal equations ("unrolled").
    s = w.T @ lam
    at_lo, at_hi = s <= lo, s >= hi
    fixed = jnp.where(at_lo, lo, jnp.where(at_hi, hi, 0.0))
    free = ~(at_lo | at_hi)
    w_free = w * free[None, :]
    if linalg == "lapack":
        tau = fixed + jnp.linalg.pinv(w_free) @ (b - w @ fixed)
        spd = jnp.asarray(True)
    else:
        x, spd = _min_norm_normal_equations(w_free, b - w @ fixed)
        tau = fixed + x
    tau = jnp.where(free, tau, fixed)
    polished_ok = (
        spd & jnp.all(tau >= lo - 1e-9 * scale(lam)) & jnp.all(tau <= hi + 1e-9 * scale(lam))
    )
    tau = jnp.where(polished_ok, jnp.clip(tau, lo, hi), jnp.clip(s, lo, hi))
    res = jnp.linalg.norm(w @ tau - b)
    feasible = (res <= 1e3 * tol * scale(lam)) & jnp.all(jnp.isfinite(tau))
    return TensionSolution(tau, feasible, res, iters)


def optimal_tensions(
    robot: Robot, pose: Pose, tau_min=None, tau_max=None, *, linalg: str = "lapack"
) -> TensionSolution:
    """Minimum-norm tensions (m,) N holding the platform still at `pose` against gravity.

    The exact minimiser of sum tau^2 subject to W tau = -w_gravity and
    tau_min <= tau <= tau_max (N, scalars or per cable; None: the robot's rating,
    `robot.tension_min` / `robot.tension_max`); check `feasible`. linalg: "lapack" or
    "unrolled" (no LAPACK kernel, for the simulator's compiled programs: see the module
    docstring).

    >>> import cdpr_jax
    >>> robot = cdpr_jax.load_robot("configs/robots/cogiro_paper.yaml")
    >>> sol = cdpr_jax.optimal_tensions(robot, cdpr_jax.make_pose([0.0, 0.0, 2.0]))
    >>> bool(sol.feasible), round(float(sol.tensions.mean()), 3)
    (True, 0.409)
    """
    tau_min = robot.tension_min if tau_min is None else tau_min
    tau_max = robot.tension_max if tau_max is None else tau_max
    w = wrench_matrix(robot, pose)
    b = -gravity_wrench(robot, pose)
    return solve_tension_qp(w, b, tau_min, tau_max, linalg=linalg)


def rest_length_command(robot: Robot, pose: Pose, tensions, stiffness_assumed=None):
    """Rest lengths (m,) m that give `tensions` at `pose`: l0 = rho(pose) - tau / K_assumed."""
    k = robot.stiffness if stiffness_assumed is None else stiffness_assumed
    return inverse_kinematics(robot, pose) - tensions / k
