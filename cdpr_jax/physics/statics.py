"""Elastic static equilibrium with slack cables: residual, analytic Jacobian, Newton FK.

Unknowns: the pose (p, R). Increments are (dp, dtheta) with R <- exp([dtheta]x) R (world
frame). With tau_i = K_i max(rho_i - l0_i, 0) the equilibrium is the stationary point of the
potential energy

    E(p, R) = sum_i K_i max(rho_i - l0_i, 0)^2 / 2 + m g z_G,

and the residual (the 6 generalised forces) is r = -grad E = (sum tau_i u_i + w,
sum (R b_i) x tau_i u_i + (R c) x w). Its Jacobian is -H with H the (symmetric at
equilibrium) stiffness matrix; an equilibrium is stable when H is positive definite. This is
the paper's square system F(X, rho, l0) = 0 with the taut-cable lengths eliminated.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cdpr_jax.physics.kinematics import Pose, cable_vectors, rotation_from_vector, skew
from cdpr_jax.physics.linalg import cholesky_solve, spd_factor, sym_eig, sym_solve
from cdpr_jax.physics.robot import Robot

__all__ = [
    "Equilibrium",
    "StaticTerms",
    "static_terms",
    "residual",
    "stiffness_matrix",
    "potential_energy",
    "solve_equilibrium",
    "apply_increment",
    "residual_tolerance",
]


class StaticTerms(NamedTuple):
    """Everything one Newton iteration needs at a pose (SI units)."""

    residual: jnp.ndarray  # (6,) N, N m: generalised force, -grad E
    hessian: jnp.ndarray  # (6, 6) stiffness matrix H = -d residual / d(dp, dtheta)
    lengths: jnp.ndarray  # (m,) m
    tensions: jnp.ndarray  # (m,) N
    taut: jnp.ndarray  # (m,) bool


@jax.jit
def static_terms(robot: Robot, l0, stiffness, pose: Pose) -> StaticTerms:
    """Residual and analytic stiffness matrix of the equilibrium at `pose` (a `jax.jit`
    function, so that a program that calls it in several places traces it once).

    Args:
        l0: (m,) m rest lengths. stiffness: (m,) N/m.
    """
    d, rho, lever = cable_vectors(robot, pose)
    taut = rho > l0
    tension = jnp.where(taut, stiffness * (rho - l0), 0.0)
    beta = tension / rho  # f_i = beta_i d_i
    alpha = jnp.where(taut, stiffness * l0 / rho**3, 0.0)
    f = beta[:, None] * d
    w = robot.weight
    rc = pose.rotation @ robot.centre_of_mass
    force = jnp.sum(f, axis=0) + w
    moment = jnp.sum(jnp.cross(lever, f), axis=0) + jnp.cross(rc, w)
    res = jnp.concatenate([force, moment])

    # S_i = beta_i I + alpha_i d_i d_i^T is d f_i / d d_i; see the module docstring.
    eye = jnp.eye(3)
    ad = alpha[:, None] * d
    h_pp = jnp.sum(beta) * eye + d.T @ ad
    rxd = jnp.cross(lever, d)  # (m, 3): r_i x d_i
    h_pt = skew(-(beta @ lever)) + ad.T @ rxd
    rr = lever.T @ (beta[:, None] * lever)
    h_tt = (
        -rr
        + jnp.sum(beta * jnp.sum(lever * lever, axis=1)) * eye
        + rxd.T @ (alpha[:, None] * rxd)
        - lever.T @ f
        + jnp.sum(f * lever) * eye
        - jnp.outer(rc, w)
        + jnp.dot(w, rc) * eye
    )
    hess = jnp.block([[h_pp, h_pt], [h_pt.T, h_tt]])
    return StaticTerms(res, hess, rho, tension, taut)


def residual(robot: Robot, l0, stiffness, pose: Pose):
    """The 6 equilibrium equations (force N, moment about p N m) at `pose`."""
    return static_terms(robot, l0, stiffness, pose).residual


def stiffness_matrix(robot: Robot, l0, stiffness, pose: Pose):
    """Symmetrised stiffness matrix H (6, 6) at `pose` (Hessian of E at an equilibrium)."""
    h = static_terms(robot, l0, stiffness, pose).hessian
    return 0.5 * (h + h.T)


def potential_energy(robot: Robot, l0, stiffness, pose: Pose):
    """Elastic plus gravitational potential energy, J (zero of height at z = 0)."""
    _, rho, _ = cable_vectors(robot, pose)
    stretch = jnp.maximum(rho - l0, 0.0)
    z_g = pose.position[2] + (pose.rotation @ robot.centre_of_mass)[2]
    return 0.5 * jnp.sum(stiffness * stretch**2) + robot.mass * robot.gravity * z_g


# The residual float64 can resolve, in multiples of eps |(K_i l0_i)_i|: rounding a cable's
# length rho_i ~ l0_i by eps rho_i moves its tension by K_i eps rho_i, so a residual much
# below eps |(K_i rho_i)_i| is out of reach however good the pose (measured: stiff cables,
# K 3e5-1e7 N/m on CoGiRo and IPAnema 1, the best residuals 1-9e-9 N; docs/experiments.md,
# `newton_tol`).
RESIDUAL_FLOOR = 4.0


def residual_tolerance(tol, l0, stiffness, axis: int = -1, xp=jnp):
    """N: the residual an FK solve must reach: `tol`, or, where it is below what float64 can
    resolve for these cables, the floor RESIDUAL_FLOOR eps |(K_i l0_i)_i| (the cables along
    `axis`; per sample in a batch, so a sample's test does not depend on the others). For the
    paper's robot (K = 1000 N/m, 8 cables of ~9 m) the floor is ~2e-11 N, far below the
    default 1e-9 N: the test is then exactly `tol`'s. xp: the array module (`numpy` for the
    NumPy baseline)."""
    kl = xp.asarray(stiffness) * xp.asarray(l0)
    floor = RESIDUAL_FLOOR * xp.finfo(xp.float64).eps * xp.sqrt(xp.sum(kl * kl, axis=axis))
    return xp.maximum(tol, floor)


def apply_increment(pose: Pose, dx) -> Pose:
    """Pose after the increment dx = (dp, dtheta): p + dp, exp([dtheta]x) R."""
    return Pose(pose.position + dx[:3], rotation_from_vector(dx[3:]) @ pose.rotation)


class Equilibrium(NamedTuple):
    """Result of `solve_equilibrium` (SI units).

    Fields: position (3,) m; rotation (3, 3); lengths rho (m,) m; tensions (m,) N;
    taut (m,) bool; residual (N, norm of the 6 equations); converged (bool: residual under
    tolerance, pose finite, every rest length positive); iterations; stable (bool: smallest
    eigenvalue of the symmetric stiffness matrix is positive); min_stiffness_eig (its value,
    SI mixed units).
    """

    position: jnp.ndarray
    rotation: jnp.ndarray
    lengths: jnp.ndarray
    tensions: jnp.ndarray
    taut: jnp.ndarray
    residual: jnp.ndarray
    converged: jnp.ndarray
    iterations: jnp.ndarray
    stable: jnp.ndarray
    min_stiffness_eig: jnp.ndarray

    @property
    def pose(self) -> Pose:
        return Pose(self.position, self.rotation)


_LINE_SEARCH = 2.0 ** -np.arange(12.0)  # NumPy: no JAX computation at import


def _descent_step(robot, l0, stiffness, pose, terms, max_rotation, max_translation):
    """Damped Newton step on the energy: eigenvalues of H made positive, Armijo backtracking."""
    h = 0.5 * (terms.hessian + terms.hessian.T)
    lam, vec = sym_eig(h, ascending=False)
    scale = jnp.max(jnp.abs(lam))
    # The floor on the modified eigenvalues keeps every component of the step within the
    # trust region: where the stiffness matrix has no curvature at all (every cable slack,
    # H = 0), the step is the trust-region step along the generalised force (the platform
    # falls under gravity until cables take the load) instead of r / 0.
    r_norm = jnp.linalg.norm(terms.residual)
    floor = jnp.maximum(jnp.maximum(1e-8 * scale, r_norm / max_translation), 1e-300)
    lam_mod = jnp.maximum(jnp.abs(lam), floor)
    dx = vec @ ((vec.T @ terms.residual) / lam_mod)
    # Trust region: keep rotations and translations of one iteration moderate.
    shrink = jnp.minimum(
        1.0,
        jnp.minimum(
            max_rotation / (jnp.linalg.norm(dx[3:]) + 1e-300),
            max_translation / (jnp.linalg.norm(dx[:3]) + 1e-300),
        ),
    )
    dx = shrink * dx
    e0 = potential_energy(robot, l0, stiffness, pose)
    slope = jnp.dot(terms.residual, dx)  # -dE/ds at s = 0 (> 0 for a descent direction)
    r0 = jnp.linalg.norm(terms.residual)

    def trial(s):
        cand = apply_increment(pose, s * dx)
        e = potential_energy(robot, l0, stiffness, cand)
        r = jnp.linalg.norm(residual(robot, l0, stiffness, cand))
        return (e <= e0 - 1e-4 * s * slope) | (r < 0.5 * r0)

    ok = jax.vmap(trial)(_LINE_SEARCH)
    first = jnp.argmax(ok)
    s = jnp.where(jnp.any(ok), jnp.asarray(_LINE_SEARCH)[first], _LINE_SEARCH[-1])
    return apply_increment(pose, s * dx)


def _newton_correction(robot, l0, stiffness, pose: Pose, threshold) -> Pose:
    """One Newton step whose derivative is the implicit-function-theorem derivative.

    The pose and the stiffness matrix are held constant (stop_gradient); only the residual
    is differentiated, so d(pose)/d(params) = H^-1 d(residual)/d(params), which is exact at a
    root. The value changes by one (tiny) Newton correction, unless that would leave a
    residual above `threshold` and above the last iterate's (a singular stiffness matrix,
    as at a neutral equilibrium, gives a wild step): the value is then the last iterate's,
    the derivative the correction's.
    """
    pose_c = jax.tree_util.tree_map(jax.lax.stop_gradient, pose)
    terms = static_terms(robot, l0, stiffness, pose_c)
    h = jax.lax.stop_gradient(0.5 * (terms.hessian + terms.hessian.T))
    factor, ok = spd_factor(h)
    dx = jnp.where(ok, cholesky_solve(factor, terms.residual), sym_solve(h, terms.residual))
    # no correction where it does not exist (a singular matrix: every cable slack at a pose
    # the iteration limit stopped at): the last iterate is returned, as documented
    dx = jnp.where(jnp.all(jnp.isfinite(dx)), dx, 0.0)
    r_old = jnp.linalg.norm(terms.residual)
    r_new = jnp.linalg.norm(residual(robot, l0, stiffness, apply_increment(pose_c, dx)))
    keep = jnp.isfinite(r_new) & ((r_new <= threshold) | (r_new <= r_old))
    return apply_increment(pose_c, jnp.where(keep, dx, dx - jax.lax.stop_gradient(dx)))


# The damped FK's trust region per iteration: the largest orientation change (rad), and by
# default the largest position change, a quarter of the shortest cable at the start pose.
MAX_ROTATION = 0.5


def default_max_translation(robot, pose0):
    """m, the damped FK's default largest position change per iteration from `pose0`: a
    quarter of the shortest cable length there."""
    return 0.25 * jnp.min(cable_vectors(robot, pose0)[1])


def solve_equilibrium(
    robot: Robot,
    l0,
    pose0: Pose,
    stiffness=None,
    *,
    tol: float = 1e-10,
    rtol: float = 1e-12,
    max_iter: int = 100,
    max_rotation: float = MAX_ROTATION,
    max_translation: float | None = None,
) -> Equilibrium:
    """Elastic forward kinematics with slack cables, warm-started at `pose0`.

    A damped Newton method on the potential energy (eigenvalue-modified stiffness matrix,
    Armijo backtracking, a trust region) started at `pose0`: it descends into the basin of
    the stable equilibrium that a platform released at `pose0` settles in, and converges
    quadratically near it. The cable configuration is the one of the returned pose:
    `taut = rho > l0`, so taut cables have rho > l0 and tension > 0, slack ones rho <= l0.

    Args:
        robot: the robot. l0: (m,) m rest lengths, one per cable (another shape, a scalar
            included, raises ValueError; a rest length <= 0 is no cable: `converged` is then
            False). pose0: start pose.
        stiffness: (m,) N/m, overrides `robot.stiffness` (e.g. a sampled real stiffness); a
            scalar is every cable's.
        tol, rtol: convergence when |residual| <= tol + rtol * m g (N), or below the
            float64 floor of stiff cables where that is larger (`residual_tolerance`).
        max_iter: iteration limit; `converged` is False when it is reached.
        max_rotation: rad, largest orientation change of one iteration.
        max_translation: m, largest position change of one iteration (default: a quarter of
            the smallest cable length at pose0).

    Returns:
        An `Equilibrium`. When `converged` is False the pose is the last iterate and must not
        be used as an equilibrium. jit-, vmap- and grad-able (gradients by the implicit
        function theorem).

    Example:
        >>> import cdpr_jax
        >>> robot = cdpr_jax.load_robot("configs/robots/cogiro_paper.yaml")
        >>> pose = cdpr_jax.make_pose([0.0, 0.0, 2.0])
        >>> l0 = cdpr_jax.inverse_kinematics(robot, pose) - 0.4 / 1000.0
        >>> eq = cdpr_jax.solve_equilibrium(robot, l0, pose)
        >>> bool(eq.converged), bool(eq.stable)
        (True, True)
    """
    m = robot.n_cables
    k = robot.stiffness if stiffness is None else jnp.asarray(stiffness, dtype=jnp.float64)
    l0 = jnp.asarray(l0, dtype=jnp.float64)
    # shapes are static (known under jit and vmap too): checked before any tracing
    if l0.shape != (m,):
        raise ValueError(f"l0: need shape ({m},), one rest length (m) per cable, got {l0.shape}")
    if k.shape not in ((), (m,)):
        raise ValueError(
            f"stiffness: need shape ({m},) or one value for every cable (N/m), got {k.shape}"
        )
    pose0 = Pose(jnp.asarray(pose0.position, jnp.float64), jnp.asarray(pose0.rotation, jnp.float64))
    threshold = residual_tolerance(tol + rtol * robot.mass * robot.gravity, l0, k)
    if max_translation is None:
        max_trans = default_max_translation(robot, pose0)
    else:
        max_trans = jnp.asarray(max_translation, jnp.float64)

    def norm_res(pose):
        return jnp.linalg.norm(residual(robot, l0, k, pose))

    def cond(state):
        _, it, rnorm = state
        return (it < max_iter) & (rnorm > threshold) & jnp.isfinite(rnorm)

    def body(state):
        pose, it, _ = state
        terms = static_terms(robot, l0, k, pose)
        pose = _descent_step(robot, l0, k, pose, terms, max_rotation, max_trans)
        return pose, it + 1, norm_res(pose)

    init = (pose0, jnp.asarray(0), norm_res(pose0))
    pose, iters, _ = jax.lax.while_loop(cond, body, init)
    pose = _newton_correction(robot, l0, k, pose, threshold)
    terms = static_terms(robot, l0, k, pose)
    rnorm = jnp.linalg.norm(terms.residual)
    finite = jnp.all(jnp.isfinite(pose.position)) & jnp.all(jnp.isfinite(pose.rotation))
    # a rest length <= 0 is no cable: no equilibrium of this robot
    converged = (rnorm <= threshold) & finite & jnp.all(l0 > 0)
    min_eig = jnp.min(sym_eig(0.5 * (terms.hessian + terms.hessian.T), ascending=False)[0])
    return Equilibrium(
        position=pose.position,
        rotation=pose.rotation,
        lengths=terms.lengths,
        tensions=terms.tensions,
        taut=terms.taut,
        residual=rnorm,
        converged=converged,
        iterations=iters,
        stable=min_eig > 0,
        min_stiffness_eig=min_eig,
    )
