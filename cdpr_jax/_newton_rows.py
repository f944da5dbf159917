"""The batch's fixed Newton iterations written on rows of samples: the fast form of
`_step._newton_fixed` under `vmap`, for the engine's main path.

Same mathematics as `_statics.static_terms`, `_linalg.spd_factor` / `cholesky_solve` and
`_statics.apply_increment` (tested against them), laid out for XLA's CPU code generator:

- Every quantity is a row over the samples of the batch: a per-cable quantity is an (m, S)
  array, a component of the pose, of the residual or an entry of the stiffness matrix is an
  (S,) array. The loops XLA emits then run over the sample axis, which it vectorises; with the
  sample axis first (`vmap` of the per-sample kernel) the innermost loops run over 3 or m
  elements and stay scalar.
- Written so, the computation is one graph of elementwise operations with many outputs, and
  XLA would duplicate every shared intermediate into each of the fusions that read it (tens of
  times: measured 40x slower). `_fence` stops that: its outputs come out of a `lax.cond`, a
  boundary no fusion crosses, so what is computed before a fence is computed once. The fences
  stand after the cable quantities, after the stiffness matrix and residual, after the
  Newton step and after the sine and cosine of the rotation update.

docs/performance.md has the measurements.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._kinematics import Pose
from ._robot import Robot
from ._statics import StaticTerms

__all__ = ["newton_rows"]


def _fence(tree, pred):
    """`tree`, unchanged, through a `lax.cond` (both branches give the same values: x * 1.0
    is x for every float, NaN included), so that XLA computes it once for all its readers."""

    def same(t):
        return jax.tree_util.tree_map(lambda x: x if x.dtype == bool else x * 1.0, t)

    return jax.lax.cond(pred, lambda t: t, same, tree)


def _row_sum(x):
    """Sum over the cable axis of an (m, S) array: an (S,) row."""
    return jnp.sum(x, axis=0)


def _terms(robot: Robot, l0, stiffness, p, rot, pred, with_matrix=True):
    """Residual (6 rows), the symmetric stiffness matrix (6 x 6 rows, or None), and the cable
    lengths, tensions and configuration ((m, S) each) at the poses p (3, S), rot (3, 3, S).
    l0, stiffness: (m, S)."""
    a_pts, b_pts = robot.exit_points, robot.platform_points
    b = [b_pts[:, j][:, None] for j in range(3)]
    lever = [
        rot[i, 0][None] * b[0] + rot[i, 1][None] * b[1] + rot[i, 2][None] * b[2] for i in range(3)
    ]
    d = [a_pts[:, i][:, None] - p[i][None] - lever[i] for i in range(3)]
    rho = jnp.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    taut = rho > l0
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


def _cholesky_step(h, r):
    """Newton step x = H^-1 r by the Cholesky factor of H (rows of samples), whether H is
    positive definite, and the factor's diagonal (as `spd_factor` and `cholesky_solve`)."""
    n = 6
    factor = [[None] * n for _ in range(n)]
    inv = [None] * n
    ok = None
    for j in range(n):
        pivot = h[j][j]
        for k in range(j):
            pivot = pivot - factor[j][k] * factor[j][k]
        ok = (pivot > 0) if ok is None else ok & (pivot > 0)
        inv[j] = 1.0 / jnp.sqrt(jnp.where(pivot > 0, pivot, 1.0))
        factor[j][j] = pivot * inv[j]
        for i in range(j + 1, n):
            v = h[i][j]
            for k in range(j):
                v = v - factor[i][k] * factor[j][k]
            factor[i][j] = v * inv[j]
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
    return x, ok, [factor[j][j] for j in range(n)]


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


def newton_rows(robot: Robot, l0, stiffness, pose: Pose, n_iter: int, tol, increment=None):
    """`jax.vmap` of `_step._newton_fixed` over a batch, computed on rows of samples.

    l0, stiffness: (S, m); pose: positions (S, 3), rotations (S, 3, 3); n_iter >= 1;
    increment (S, 6), optional: the iterations start from `pose` moved by it (as
    `apply_increment`: the step's secant predictor).
    Returns (pose, terms, rnorm, converged, cond) shaped as the vmapped kernel's, except that
    terms.hessian is None (the end pose's stiffness matrix is never formed).
    """
    if n_iter < 1:
        raise ValueError(f"n_iter: must be >= 1, got {n_iter}")
    l0_rows, k_rows = l0.T, stiffness.T
    p = pose.position.T
    rot = jnp.transpose(pose.rotation, (1, 2, 0))
    # any scalar of the data: both branches of a fence give the same values
    pred = l0_rows[0, 0] == l0_rows[0, 0]
    if increment is not None:
        inc = increment.T
        p = jnp.stack([p[i] + inc[i] for i in range(3)])
        rot = _rotate([inc[3], inc[4], inc[5]], rot, pred)
        p, rot = _fence((p, rot), pred)
    for _ in range(n_iter):
        res, h, _, _, _ = _terms(robot, l0_rows, k_rows, p, rot, pred)
        dx, ok, diag = _cholesky_step(h, res)
        dx = [jnp.where(ok, x, 0.0) for x in dx]
        dx, ok, diag = _fence((dx, ok, diag), pred)
        p = jnp.stack([p[i] + dx[i] for i in range(3)])
        rot = _rotate(dx[3:], rot, pred)
        p, rot = _fence((p, rot), pred)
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
    converged = (rnorm <= tol) & ok & finite
    terms = StaticTerms(jnp.stack(res, axis=1), None, rho.T, tension.T, taut.T)
    return Pose(position, jnp.transpose(rot, (2, 0, 1))), terms, rnorm, converged, cond
