"""The batch's fixed Newton iterations written on rows of samples: the fast form of
`step._newton_fixed` under `vmap`, for the engine's main path.

Same mathematics as `statics.static_terms`, `linalg.spd_factor` / `cholesky_solve` and
`statics.apply_increment` (tested against them), laid out for XLA's CPU code generator:

- Every quantity is a row over the samples of the batch: a per-cable quantity is an (m, S)
  array, a component of the pose, of the residual or an entry of the stiffness matrix is an
  (S,) array. The loops XLA emits then run over the sample axis, which it vectorises; with the
  sample axis first (`vmap` of the per-sample kernel) the innermost loops run over 3 or m
  elements and stay scalar.
- `_terms`, `_cholesky_step` and `_rotate` are `jax.jit` functions: a program that calls
  one in several places (the Newton iterations, the extra iterations, the end residual)
  traces it once for each shape of the rows.
- Written so, the computation is one graph of elementwise operations with many outputs, and
  XLA would duplicate every shared intermediate into each of the fusions that read it (tens of
  times). `_fence` stops that: its outputs come out of a `lax.cond`, a
  boundary no fusion crosses, so what is computed before a fence is computed once. The fences
  stand after the cable quantities, after the stiffness matrix and residual, after the
  Newton step and after the sine and cosine of the rotation update.

docs/performance.md has the measurements.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from cdpr_jax._types import FKSolution
from cdpr_jax.physics.kinematics import Pose
from cdpr_jax.physics.robot import Robot
from cdpr_jax.physics.statics import StaticTerms, residual_tolerance

__all__ = ["newton_rows", "safeguarded_rows", "factor_at", "pack_factor"]


def _fence(tree, pred):
    """`tree`, unchanged, through a `lax.cond` (both branches give the same values: x * 1.0
    is x for every float, NaN included), so that XLA computes it once for all its readers."""

    def same(t):
        return jax.tree_util.tree_map(lambda x: x if x.dtype == bool else x * 1.0, t)

    return jax.lax.cond(pred, lambda t: t, same, tree)


def _row_sum(x):
    """Sum over the cable axis of an (m, S) array: an (S,) row."""
    return jnp.sum(x, axis=0)


def cable_rows(robot: Robot, p, rot, xp=jnp):
    """The lever arms R b_i and cable vectors d_i = A_i - p - R b_i (3 lists of (m, S) rows
    each) and the cable lengths rho (m, S) at the poses p (3, S), rot (3, 3, S). `robot`:
    anything with exit_points and platform_points; xp: the array namespace (numpy for the
    NumPy baseline)."""
    a_pts, b_pts = robot.exit_points, robot.platform_points
    b = [b_pts[:, j][:, None] for j in range(3)]
    lever = [
        rot[i, 0][None] * b[0] + rot[i, 1][None] * b[1] + rot[i, 2][None] * b[2] for i in range(3)
    ]
    d = [a_pts[:, i][:, None] - p[i][None] - lever[i] for i in range(3)]
    rho = xp.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    return lever, d, rho


@functools.partial(jax.jit, static_argnames=("with_matrix",))
def _terms(robot: Robot, l0, stiffness, p, rot, pred, with_matrix=True, frozen=None):
    """Residual (6 rows), the symmetric stiffness matrix (6 x 6 rows, or None), and the cable
    lengths, tensions and configuration ((m, S) each) at the poses p (3, S), rot (3, 3, S).
    l0, stiffness: (m, S). `frozen` (m, S) bool, optional: the cable configuration is that one
    instead of rho > l0, and the tensions K (rho - l0) of its taut cables keep their sign (the
    smooth equilibrium system of that configuration, for the jump's tangent predictor)."""
    lever, d, rho = cable_rows(robot, p, rot)
    taut = rho > l0 if frozen is None else frozen
    tension = jnp.where(taut, stiffness * (rho - l0), 0.0)
    inv_rho = 1.0 / rho
    beta = tension * inv_rho  # f_i = beta_i d_i
    alpha = jnp.where(taut, stiffness * l0 * inv_rho * inv_rho * inv_rho, 0.0)
    rxd = [
        lever[1] * d[2] - lever[2] * d[1],
        lever[2] * d[0] - lever[0] * d[2],
        lever[0] * d[1] - lever[1] * d[0],
    ]
    lever, d, rxd, beta, alpha, rho, tension, taut = _fence(
        (jnp.stack(lever), jnp.stack(d), jnp.stack(rxd), beta, alpha, rho, tension, taut), pred
    )
    w, c = robot.weight, robot.centre_of_mass
    rc = [rot[i, 0] * c[0] + rot[i, 1] * c[1] + rot[i, 2] * c[2] for i in range(3)]
    rcw = [rc[1] * w[2] - rc[2] * w[1], rc[2] * w[0] - rc[0] * w[2], rc[0] * w[1] - rc[1] * w[0]]
    res = [_row_sum(beta * d[i]) + w[i] for i in range(3)]
    res += [_row_sum(beta * rxd[i]) + rcw[i] for i in range(3)]
    if not with_matrix:
        return res, None, rho, tension, taut
    # the blocks of `static_terms`, symmetrised as 0.5 (H + H^T)
    sum_beta = _row_sum(beta)
    bl = [_row_sum(beta * lever[i]) for i in range(3)]  # skew(-bl) is in the pt block
    diag_tt = _row_sum(beta * sum(lever[i] * (lever[i] + d[i]) for i in range(3)))
    diag_tt = diag_tt + (w[0] * rc[0] + w[1] * rc[1] + w[2] * rc[2])
    skew_bl = [[None, bl[2], -bl[1]], [-bl[2], None, bl[0]], [bl[1], -bl[0], None]]
    h = [[None] * 6 for _ in range(6)]
    for i in range(3):
        for j in range(i, 3):
            h[i][j] = _row_sum(alpha * d[i] * d[j]) + (sum_beta if i == j else 0.0)
        for j in range(3):
            pt = _row_sum(alpha * d[i] * rxd[j])
            h[i][3 + j] = pt if skew_bl[i][j] is None else pt + skew_bl[i][j]
        for j in range(i, 3):
            cables = alpha * rxd[i] * rxd[j] - beta * (
                lever[i] * lever[j] + 0.5 * (lever[i] * d[j] + lever[j] * d[i])
            )
            tt = _row_sum(cables) - 0.5 * (rc[i] * w[j] + rc[j] * w[i])
            h[3 + i][3 + j] = tt + diag_tt if i == j else tt
    for i in range(6):
        for j in range(i):
            h[i][j] = h[j][i]
    res, h = _fence((res, h), pred)
    return res, h, rho, tension, taut


def cholesky_factor_rows(h, xp=jnp):
    """The Cholesky factor of H (6 x 6 rows of samples): its lower triangle (a list of rows,
    factor[i][j] for j <= i) and whether H is positive definite (as `spd_factor`). Where H is
    not positive definite the factor is not meaningful, and some diagonal entry of it is not
    positive (the pivot itself is kept there), so that `factor_ok` reads the same test back
    from a stored factor. xp: the array namespace (numpy for the NumPy baseline)."""
    n = 6
    factor = [[None] * (i + 1) for i in range(n)]
    inv = [None] * n
    ok = None
    for j in range(n):
        pivot = h[j][j]
        for k in range(j):
            pivot = pivot - factor[j][k] * factor[j][k]
        ok = (pivot > 0) if ok is None else ok & (pivot > 0)
        inv[j] = 1.0 / xp.sqrt(xp.where(pivot > 0, pivot, 1.0))
        factor[j][j] = pivot * inv[j]
        for i in range(j + 1, n):
            v = h[i][j]
            for k in range(j):
                v = v - factor[i][k] * factor[j][k]
            factor[i][j] = v * inv[j]
    return factor, ok


def cholesky_solve_rows(factor, r):
    """x = H^-1 r from the lower Cholesky factor of H (`cholesky_factor_rows`), 6 rows."""
    n = 6
    y = [None] * n
    for i in range(n):
        s = r[i]
        for k in range(i):
            s = s - factor[i][k] * y[k]
        y[i] = s / factor[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - factor[k][i] * x[k]
        x[i] = s / factor[i][i]
    return x


def pack_factor(factor, xp=jnp):
    """A factor's lower triangle as one (S, 21) array (row by row), to carry in a state."""
    return xp.stack([x for row in factor for x in row], axis=1)


def unpack_factor(packed):
    """The lower triangle (list of rows of (S,) arrays) of a `pack_factor` array."""
    rows, at = [], 0
    for i in range(6):
        rows.append([packed[:, at + j] for j in range(i + 1)])
        at += i + 1
    return rows


def factor_ok(factor):
    """Whether the matrix of a factor from `cholesky_factor_rows` is positive definite."""
    ok = factor[0][0] > 0
    for j in range(1, 6):
        ok = ok & (factor[j][j] > 0)
    return ok


def cholesky_rows(h, r, xp=jnp):
    """Newton step x = H^-1 r by the Cholesky factor of H (6 x 6 rows of samples, 6 rows),
    whether H is positive definite, and the factor's diagonal (as `spd_factor` and
    `cholesky_solve`); where H is not positive definite, x is not meaningful. xp: the array
    namespace (numpy for the NumPy baseline)."""
    x, ok, factor = cholesky_rows_factor(h, r, xp)
    return x, ok, [factor[j][j] for j in range(6)]


def cholesky_rows_factor(h, r, xp=jnp):
    """`cholesky_rows` that also returns the whole factor (for the state's carried factor)
    instead of its diagonal: (x, ok, factor)."""
    factor, ok = cholesky_factor_rows(h, xp)
    return cholesky_solve_rows(factor, r), ok, factor


_cholesky_step = jax.jit(cholesky_rows)
_cholesky_step_factor = jax.jit(cholesky_rows_factor)
_cholesky_solve = jax.jit(cholesky_solve_rows)


@jax.jit
def _rotate(dtheta, rot, pred):
    """exp([dtheta]x) rot (as `rotation_from_vector` and `apply_increment`), rows of samples."""
    wx, wy, wz = dtheta
    theta2 = wx * wx + wy * wy + wz * wz
    small = theta2 < 1e-12
    t2 = jnp.where(small, 1.0, theta2)
    theta = jnp.sqrt(t2)
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / t2)
    a, b = _fence((a, b), pred)
    k = [[None, -wz, wy], [wz, None, -wx], [-wy, wx, None]]

    def k2(i, j):
        terms = [k[i][m] * k[m][j] for m in range(3) if k[i][m] is not None and k[m][j] is not None]
        return sum(terms[1:], terms[0])

    e = [
        [1.0 + b * k2(i, j) if i == j else a * k[i][j] + b * k2(i, j) for j in range(3)]
        for i in range(3)
    ]
    return jnp.stack(
        [
            jnp.stack(
                [e[i][0] * rot[0, j] + e[i][1] * rot[1, j] + e[i][2] * rot[2, j] for j in range(3)]
            )
            for i in range(3)
        ]
    )


def newton_rows(
    robot: Robot,
    l0,
    stiffness,
    pose: Pose,
    n_iter: int,
    tol,
    increment=None,
    frozen=None,
    l0_before=None,
    origin=None,
    reach=None,
    factor_before=None,
    with_factor=False,
):
    """`jax.vmap` of `step._newton_fixed` over a batch, computed on rows of samples.

    l0, stiffness: (S, m); pose: positions (S, 3), rotations (S, 3, 3); n_iter >= 1;
    increment (S, 6), optional: the iterations start from `pose` moved by it (as
    `apply_increment`: the step's secant predictor). frozen (S, m) bool and l0_before (S, m),
    optional, together: `pose` is the equilibrium of the rest lengths l0_before with the
    cables `frozen` taut, and the rest lengths jumped to l0; the first iteration is then the
    tangent (Euler) predictor of the continuation in the rest lengths: the step
    H^-1 r with H the stiffness matrix at l0_before and r the residual after the jump of the
    smooth system of that configuration (signed tensions: see `_terms`), which is linear in
    the rest lengths. origin (S, 3), optional: where the reach is measured from
    (default: `pose`'s positions); reach (S,), optional: the reach so far (of earlier
    iterations of the same solve). factor_before (S, 21), optional, with `frozen` instead of
    l0_before: the tangent predictor's matrix is given by its Cholesky factor (`pack_factor`),
    that of the last Newton iteration of the solve that found `pose` (the engine carries it
    in the state: the matrix at a pose one Newton step, the error of that solve's
    predictor, from `pose`, at the same rest lengths), so the predictor forms no stiffness
    matrix.
    Returns an `FKSolution` shaped as the vmapped kernel's, except that terms.hessian is None
    (the end pose's stiffness matrix is never formed); with `with_factor`, (that
    `FKSolution`, the packed Cholesky factor (S, 21) of the last iteration's matrix).
    """
    if n_iter < 1:
        raise ValueError(f"n_iter: must be >= 1, got {n_iter}")
    l0_rows, k_rows = l0.T, stiffness.T
    p = pose.position.T
    rot = jnp.transpose(pose.rotation, (1, 2, 0))
    o = p if origin is None else origin.T
    far = jnp.zeros(p.shape[1:]) if reach is None else reach

    def distance(p):
        return jnp.sqrt(sum((p[i] - o[i]) * (p[i] - o[i]) for i in range(3)))

    # any scalar of the data: both branches of a fence give the same values
    pred = l0_rows[0, 0] == l0_rows[0, 0]
    if increment is not None:
        inc = increment.T
        p = jnp.stack([p[i] + inc[i] for i in range(3)])
        rot = _rotate([inc[3], inc[4], inc[5]], rot, pred)
        p, rot = _fence((p, rot), pred)
        far = jnp.maximum(far, distance(p))

    def special(it):
        """Whether iteration `it` differs from a plain Newton iteration (the predictor of a
        jump, the one whose factor goes on)."""
        return (frozen is not None and it == 0) or (with_factor and it == n_iter - 1)

    def iteration(it, p, rot, far):
        factor = None
        if frozen is not None and it == 0 and factor_before is not None:
            # the tangent predictor from the carried factor: only the residual after the jump
            res, _, _, _, _ = _terms(
                robot, l0_rows, k_rows, p, rot, pred, with_matrix=False, frozen=frozen.T
            )
            carried = unpack_factor(factor_before)
            dx, ok = _cholesky_solve(carried, res), factor_ok(carried)
            diag = [carried[j][j] for j in range(6)]
        else:
            if frozen is not None and it == 0 and l0_before is None:
                res, h, _, _, _ = _terms(robot, l0_rows, k_rows, p, rot, pred, frozen=frozen.T)
            elif frozen is not None and it == 0:
                # the tangent predictor: the stiffness matrix of the equilibrium before the
                # jump (rest lengths l0_before, its configuration), the residual of the smooth
                # system of that configuration after it
                fix = frozen.T
                _, h, _, _, _ = _terms(robot, l0_before.T, k_rows, p, rot, pred, frozen=fix)
                res, _, _, _, _ = _terms(
                    robot, l0_rows, k_rows, p, rot, pred, with_matrix=False, frozen=fix
                )
            else:
                res, h, _, _, _ = _terms(robot, l0_rows, k_rows, p, rot, pred)
            if with_factor and it == n_iter - 1:  # the factor the state carries on
                dx, ok, factor = _cholesky_step_factor(h, res)
                diag = [factor[j][j] for j in range(6)]
            else:
                dx, ok, diag = _cholesky_step(h, res)
        dx = [jnp.where(ok, x, 0.0) for x in dx]
        dx, ok, diag, factor = _fence((dx, ok, diag, factor), pred)
        p = jnp.stack([p[i] + dx[i] for i in range(3)])
        rot = _rotate(dx[3:], rot, pred)
        p, rot = _fence((p, rot), pred)
        far = jnp.maximum(far, distance(p))  # NaN (a lost pose) propagates
        return p, rot, far, ok, diag, factor

    # A run of two or more plain iterations is one loop body (the fences make each iteration
    # the same computation either way, so the same floats): XLA compiles one iteration's
    # kernels, not one copy per iteration (the start states' 4 iterations).
    factor, it = None, 0
    while it < n_iter:
        run = 0
        while it + run < n_iter and not special(it + run):
            run += 1
        if run >= 2:

            def plain(_, c, first=it):  # every iteration of the run is the same
                return iteration(first, *c[:3])[:5]

            zero = jnp.zeros(p.shape[1:])
            start = (p, rot, far, zero == 0, [zero] * 6)
            p, rot, far, ok, diag = jax.lax.fori_loop(0, run, plain, start)
            it += run
        else:
            p, rot, far, ok, diag, factor = iteration(it, p, rot, far)
            it += 1
    solved = _solution(robot, l0_rows, k_rows, p, rot, pred, ok, diag, tol, far)
    if not with_factor:
        return solved
    if factor is None:  # the only iteration was the predictor: its factor goes on
        return solved, factor_before
    return solved, pack_factor(factor)


@jax.jit
def factor_at(robot: Robot, l0, stiffness, pose: Pose):
    """The packed Cholesky factor (S, 21) of the stiffness matrix at `pose` (l0, stiffness
    (S, m)): the factor a state starts with, for the first jump's tangent predictor."""
    l0_rows = l0.T
    p, rot = pose.position.T, jnp.transpose(pose.rotation, (1, 2, 0))
    pred = l0_rows[0, 0] == l0_rows[0, 0]
    _, h, _, _, _ = _terms(robot, l0_rows, stiffness.T, p, rot, pred)
    return pack_factor(cholesky_factor_rows(h)[0])


def _solution(robot, l0_rows, k_rows, p, rot, pred, ok, diag, tol, reach) -> FKSolution:
    """The `FKSolution` at the poses p (3, S), rot (3, 3, S) reached by an iteration whose
    stiffness matrix was positive definite where `ok`, with its Cholesky diagonal `diag`:
    the end residual (no matrix), the convergence test and the condition estimate."""
    res, _, rho, tension, taut = _terms(robot, l0_rows, k_rows, p, rot, pred, with_matrix=False)
    diag = [jnp.abs(x) for x in diag]
    big, small = diag[0], diag[0]
    for x in diag[1:]:
        big, small = jnp.maximum(big, x), jnp.minimum(small, x)
    cond = jnp.where(ok, (big / small) ** 2, jnp.inf)
    rnorm = jnp.sqrt(sum(x * x for x in res))
    position = p.T
    finite = (
        jnp.isfinite(position[:, 0]) & jnp.isfinite(position[:, 1]) & jnp.isfinite(position[:, 2])
    )
    converged = (rnorm <= residual_tolerance(tol, l0_rows, k_rows, axis=0)) & ok & finite
    terms = StaticTerms(jnp.stack(res, axis=1), None, rho.T, tension.T, taut.T)
    return FKSolution(
        Pose(position, jnp.transpose(rot, (2, 0, 1))), terms, rnorm, converged, cond, reach
    )


#: the fractions of the Newton step the safeguarded iteration tries, in order
BACKTRACK_STEPS = (1.0, 0.5, 0.25, 0.125)


def sufficient_decrease(s, e, e0, slope, xp=jnp):
    """Armijo's test of the trial step s (energy e) from the energy e0 with slope -dE/ds at
    s = 0, with a slack of 1e-12 J (relative to the energy) under which the energy's own
    round-off decides nothing: near the equilibrium the full Newton step is taken."""
    return e <= e0 - 1e-4 * s * slope + 1e-12 * (1.0 + xp.abs(e0))


def choose_trial(trials, e0, slope, xp=jnp):
    """The backtracking's choice among `trials`, one (positions (3, S), rotations (3, 3, S),
    energies (S,)) for each s of BACKTRACK_STEPS: per sample the first that passes
    `sufficient_decrease`, else the one of least energy. xp: the array namespace (numpy for the
    NumPy baseline). Returns (positions, rotations)."""
    best_p, best_r, best_e = trials[-1]
    for pt, rt, e in reversed(trials[:-1]):
        better = e < best_e
        best_p = xp.where(better[None], pt, best_p)
        best_r = xp.where(better[None, None], rt, best_r)
        best_e = xp.where(better, e, best_e)
    chosen_p, chosen_r, found = best_p, best_r, xp.zeros(e0.shape, dtype=bool)
    for s, (pt, rt, e) in zip(BACKTRACK_STEPS, trials, strict=True):
        take = ~found & sufficient_decrease(s, e, e0, slope, xp)
        chosen_p = xp.where(take[None], pt, chosen_p)
        chosen_r = xp.where(take[None, None], rt, chosen_r)
        found = found | take
    return chosen_p, chosen_r


def _energy(robot: Robot, l0, stiffness, p, rot):
    """Potential energy (S,) J at the poses (rows), as `statics.potential_energy`."""
    _, _, rho = cable_rows(robot, p, rot)
    stretch = jnp.maximum(rho - l0, 0.0)
    c = robot.centre_of_mass
    z_g = p[2] + rot[2, 0] * c[0] + rot[2, 1] * c[1] + rot[2, 2] * c[2]
    return 0.5 * _row_sum(stiffness * stretch * stretch) + robot.mass * robot.gravity * z_g


def safeguarded_rows(
    robot: Robot, l0, stiffness, sol: FKSolution, tol, max_step, max_rotation, origin
) -> FKSolution:
    """One safeguarded Newton iteration on rows from `sol` (the extra iterations of the
    samples whose plain Newton iterations were not accepted, `step._more_iterations`).

    The Newton step of the stiffness matrix H; where H is not positive definite, of
    H + mu I with mu = trace(|H|) / 6 + |r| / max_step (so that it exists where H = 0, every
    cable slack: then it is a step along the generalised force, the platform falls under
    gravity); shortened to the trust region (|dp| <= max_step m, |dtheta| <= max_rotation
    rad); then the first of the steps s = 1, 1/2, 1/4, 1/8 of it that decreases the potential
    energy (Armijo), else the one of least energy. A full step that needs none of this is the
    plain Newton iteration, bit for bit. The shifted solve and the shorter trials are computed
    only when some sample of the rows needs them (each behind a `lax.cond`; a sample's result
    is the same either way). l0, stiffness: (S, m); origin (S, 3): where the reach is measured
    from. Returns the new `FKSolution`."""
    l0_rows, k_rows = l0.T, stiffness.T
    p = sol.pose.position.T
    rot = jnp.transpose(sol.pose.rotation, (1, 2, 0))
    o = origin.T
    pred = l0_rows[0, 0] == l0_rows[0, 0]
    res, h, _, _, _ = _terms(robot, l0_rows, k_rows, p, rot, pred)
    dx, ok, diag = _cholesky_step(h, res)

    def shifted_step(dx):
        # where H is not positive definite: the step of H + mu I (rarely needed: only when
        # some sample of the rows needs it, a `lax.cond`; the others keep their Newton step)
        r_norm = jnp.sqrt(sum(x * x for x in res))
        trace = sum(jnp.abs(h[i][i]) for i in range(6))
        mu = trace / 6.0 + r_norm / max_step
        shifted = [[h[i][j] + mu if i == j else h[i][j] for j in range(6)] for i in range(6)]
        dx_s, ok_s, _ = _cholesky_step(shifted, res)
        return [jnp.where(ok, x, jnp.where(ok_s, y, 0.0)) for x, y in zip(dx, dx_s, strict=True)]

    dx = jax.lax.cond(jnp.all(ok), lambda d: d, shifted_step, dx)
    t_norm = jnp.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2])
    r_step = jnp.sqrt(dx[3] * dx[3] + dx[4] * dx[4] + dx[5] * dx[5])
    shrink = jnp.minimum(
        1.0,
        jnp.minimum(
            max_step / jnp.maximum(t_norm, 1e-300), max_rotation / jnp.maximum(r_step, 1e-300)
        ),
    )
    dx = [jnp.where(shrink < 1.0, shrink * x, x) for x in dx]
    dx, ok, diag = _fence((dx, ok, diag), pred)
    e0 = _energy(robot, l0_rows, k_rows, p, rot)
    slope = sum(r * x for r, x in zip(res, dx, strict=True))  # -dE/ds at s = 0

    def trial(s):
        step = dx if s == 1.0 else [s * x for x in dx]
        pt = jnp.stack([p[i] + step[i] for i in range(3)])
        rt = _rotate(step[3:], rot, pred)
        pt, rt = _fence((pt, rt), pred)
        return pt, rt, _energy(robot, l0_rows, k_rows, pt, rt)

    full = trial(1.0)

    def backtrack(full):
        # some sample's full step does not decrease the energy enough: the shorter trials
        # (only then, a `lax.cond`; a sample whose full step passes keeps it)
        return choose_trial([full] + [trial(s) for s in BACKTRACK_STEPS[1:]], e0, slope)

    chosen_p, chosen_r = jax.lax.cond(
        jnp.all(sufficient_decrease(1.0, full[2], e0, slope)), lambda f: f[:2], backtrack, full
    )
    p, rot = _fence((chosen_p, chosen_r), pred)
    dist = jnp.sqrt(sum((p[i] - o[i]) * (p[i] - o[i]) for i in range(3)))
    return _solution(
        robot, l0_rows, k_rows, p, rot, pred, ok, diag, tol, jnp.maximum(sol.reach, dist)
    )
