"""The engine's FK solve path in NumPy, batched over samples: for the benchmark's baseline
(`cdpr_jax.baseline.numpy_step`) only.

The same mathematics as `newton_rows.newton_rows` / `safeguarded_rows` and `step._solve_batch`:
Newton iterations with the analytic stiffness matrix, its Cholesky factor (positive
definiteness and the condition estimate from the factor's diagonal, no step where the matrix
is not positive definite), the secant predictor, the jump's tangent predictor (the stiffness
matrix of the configuration before the jump at the rest lengths before it, the residual after
it of the smooth system of that configuration), the reach of the iterates from the previous
pose, the acceptance rule (converged and reach <= branch_radius), and up to
`newton_extra_iterations` safeguarded iterations (trust region, shifted matrix where it is not
positive definite, energy backtracking) for the samples not accepted, each stopping when
accepted.

Laid out as the engine's `newton_rows`: every per-cable quantity an (m, S) array, every
component of the pose and residual and every entry of the stiffness matrix and of its
Cholesky factor an (S,) row. NumPy then runs each operation over whole rows of samples; with
the sample axis first, its reductions over the 3 components or 8 cables of (S, 3, 8) arrays,
its `einsum` and `matmul` on stacked 8 x 3 matrices and `np.linalg` on stacked 6 x 6 systems
loop over the samples in small pieces (docs/performance.md, "Throughput now", has the
measurements). The entry points (`solve`, `terms`, `rotate`, `equilibrium`) take and give
sample-first arrays; the solve path converts once at its entry and exit.

Only the rare rescue is simpler than the engine's (see `solve`): the engine's damped FK
(eigenvalue-modified Newton with backtracking, `statics.solve_equilibrium`, then one Newton
iteration) is replaced by up to DAMPED_ITERATIONS of the safeguarded iterations, from the
previous pose, or along the same continuation path in the rest lengths after a jump. The
baseline counts the samples that reach it (`Solve` callers get the mask), so that a figure
that leans on it can be told apart.

Every function works on NaN poses (lost samples) without warnings: callers run it under
`np.errstate(all="ignore")`, as the engine propagates NaN silently.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cdpr_jax.engine.step import DAMPED_ITERATIONS, LossReason
from cdpr_jax.physics.newton_rows import (
    BACKTRACK_STEPS,
    cable_rows,
    cholesky_factor_rows,
    cholesky_rows,
    cholesky_rows_factor,
    cholesky_solve_rows,
    choose_trial,
    factor_ok,
    pack_factor,
    unpack_factor,
)
from cdpr_jax.physics.statics import MAX_ROTATION, residual_tolerance

__all__ = ["RobotArrays", "Solve", "robot_arrays", "terms", "rotate", "equilibrium", "solve"]


class RobotArrays(NamedTuple):
    """The robot as the NumPy steps take it: exit points (m, 3) m, platform points (m, 3) m,
    weight m g N (the centre of mass at the platform's reference point)."""

    exit_points: np.ndarray
    platform_points: np.ndarray
    weight: float


def robot_arrays(robot) -> RobotArrays:
    """`RobotArrays` of a `Robot`; ValueError if its centre of mass is off the platform's
    reference point (the NumPy steps leave out its moment)."""
    if np.any(np.asarray(robot.centre_of_mass) != 0.0):
        raise ValueError(
            "centre_of_mass: the NumPy baseline assumes it at the platform's reference point,"
            f" got {np.asarray(robot.centre_of_mass).tolist()} m"
        )
    return RobotArrays(
        np.asarray(robot.exit_points),
        np.asarray(robot.platform_points),
        float(robot.mass * robot.gravity),
    )


def _rows(x):
    """(S, ...) -> (..., S), contiguous."""
    return np.ascontiguousarray(np.moveaxis(x, 0, -1))


def _samples(x):
    """(..., S) -> (S, ...), contiguous."""
    return np.ascontiguousarray(np.moveaxis(x, -1, 0))


def _terms(robot_np: RobotArrays, l0, k, p, rot, frozen=None, with_matrix=True):
    """Residual (6 rows), the symmetric stiffness matrix (6 x 6 rows, None unless
    with_matrix), cable lengths, tensions and configuration ((m, S) each) at the poses, the
    formulas of `newton_rows._terms`. l0, k: (m, S). `frozen` (m, S) bool: the
    configuration is that one, and the tensions K (rho - l0) of its taut cables keep their
    sign (the smooth system of that configuration)."""
    lever, d, rho = cable_rows(robot_np, p, rot, np)
    taut = rho > l0 if frozen is None else frozen
    tension = np.where(taut, k * (rho - l0), 0.0)
    inv = 1.0 / rho
    beta = tension * inv
    rxd = [
        lever[1] * d[2] - lever[2] * d[1],
        lever[2] * d[0] - lever[0] * d[2],
        lever[0] * d[1] - lever[1] * d[0],
    ]
    res = [np.sum(beta * d[i], axis=0) for i in range(3)]
    res[2] = res[2] - robot_np.weight
    res += [np.sum(beta * rxd[i], axis=0) for i in range(3)]
    if not with_matrix:
        return res, None, rho, tension, taut
    alpha = np.where(taut, k * l0 * inv * inv * inv, 0.0)
    sum_beta = np.sum(beta, axis=0)
    bl = [np.sum(beta * lever[i], axis=0) for i in range(3)]
    diag_tt = np.sum(beta * sum(lever[i] * (lever[i] + d[i]) for i in range(3)), axis=0)
    skew_bl = [[None, bl[2], -bl[1]], [-bl[2], None, bl[0]], [bl[1], -bl[0], None]]
    ad = [alpha * d[i] for i in range(3)]
    h = [[None] * 6 for _ in range(6)]
    for i in range(3):
        for j in range(i, 3):
            h[i][j] = np.sum(ad[i] * d[j], axis=0) + (sum_beta if i == j else 0.0)
        for j in range(3):
            pt = np.sum(ad[i] * rxd[j], axis=0)
            h[i][3 + j] = pt if skew_bl[i][j] is None else pt + skew_bl[i][j]
        for j in range(i, 3):
            cables = alpha * rxd[i] * rxd[j] - beta * (
                lever[i] * lever[j] + 0.5 * (lever[i] * d[j] + lever[j] * d[i])
            )
            tt = np.sum(cables, axis=0)
            h[3 + i][3 + j] = tt + diag_tt if i == j else tt
    for i in range(6):
        for j in range(i):
            h[i][j] = h[j][i]
    return res, h, rho, tension, taut


def terms(robot_np: RobotArrays, l0, k, p, rot):
    """Residual (S, 6), symmetric stiffness matrix (S, 6, 6) and tensions (S, m) of a batch
    (sample-first arrays: l0, k (S, m), p (S, 3), rot (S, 3, 3))."""
    res, h, _, tau, _ = _terms(robot_np, _rows(l0), _rows(k), _rows(p), _rows(rot))
    return np.stack(res, axis=1), _samples(np.array(h)), tau.T


def cholesky_step(h, r):
    """The Newton step x = H^-1 r by the Cholesky factor of H (6 x 6 rows, 6 rows),
    `newton_rows.cholesky_rows` on NumPy rows: (x (6 rows), positive definite (S,), |diagonal
    of the factor| (6 rows)). Where H is not positive definite, x is not meaningful."""
    x, ok, diag = cholesky_rows(h, r, np)
    return x, ok, [np.abs(d) for d in diag]


def _rotate(dtheta, rot):
    """exp([dtheta]x) rot on rows (dtheta 3 rows, rot (3, 3, S)), as `newton_rows._rotate`
    (its series under 1e-6 rad)."""
    wx, wy, wz = dtheta
    theta2 = wx * wx + wy * wy + wz * wz
    small = theta2 < 1e-12
    t2 = np.where(small, 1.0, theta2)
    theta = np.sqrt(t2)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(theta) / theta)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(theta)) / t2)
    kk = [[None, -wz, wy], [wz, None, -wx], [-wy, wx, None]]

    def k2(i, j):
        t = [kk[i][q] * kk[q][j] for q in range(3) if kk[i][q] is not None and kk[q][j] is not None]
        return sum(t[1:], t[0])

    e = [
        [1.0 + b * k2(i, j) if i == j else a * kk[i][j] + b * k2(i, j) for j in range(3)]
        for i in range(3)
    ]
    return np.stack(
        [
            np.stack(
                [e[i][0] * rot[0, j] + e[i][1] * rot[1, j] + e[i][2] * rot[2, j] for j in range(3)]
            )
            for i in range(3)
        ]
    )


def rotate(dtheta, rot):
    """exp([dtheta]x) rot for a batch (dtheta (S, 3), rot (S, 3, 3))."""
    return _samples(_rotate(list(_rows(dtheta)), _rows(rot)))


class Solve(NamedTuple):
    """A batch's FK result, as the engine's `FKSolution`: pose, residual norm N, cable
    lengths m, tensions N and configuration at the pose, converged, the condition estimate,
    and the reach m (the farthest iterate from the previous pose). Inside the solve path the
    sample axis is last (position (3, S), rotation (3, 3, S), per-cable (m, S)); `solve`
    and `equilibrium` give it first (`by_sample`)."""

    position: np.ndarray
    rotation: np.ndarray
    residual: np.ndarray
    lengths: np.ndarray
    tensions: np.ndarray
    taut: np.ndarray
    converged: np.ndarray
    condition: np.ndarray
    reach: np.ndarray

    def take(self, idx) -> Solve:
        """The samples `idx` (sample axis last)."""
        return Solve(*(x[..., idx] for x in self))

    def put(self, idx, part: Solve) -> None:
        """Write `part` into the samples `idx`, in place (sample axis last)."""
        for full, new in zip(self, part, strict=True):
            full[..., idx] = new

    def by_sample(self) -> Solve:
        return Solve(*(_samples(x) for x in self))


def _finish(robot_np, l0, k, p, rot, ok, diag, tol, reach) -> Solve:
    """The end residual and the `Solve` of the last iterate; positive definiteness and the
    condition estimate come from the last iteration's factor (as the engine's)."""
    res, _, rho, tau, taut = _terms(robot_np, l0, k, p, rot, with_matrix=False)
    big, small = diag[0], diag[0]
    for x in diag[1:]:
        big, small = np.maximum(big, x), np.minimum(small, x)
    cond = np.where(ok, (big / small) ** 2, np.inf)
    rnorm = np.sqrt(sum(x * x for x in res))
    # the engine's test: tol, or float64's floor of stiff cables
    conv = (rnorm <= residual_tolerance(tol, l0, k, axis=0, xp=np)) & ok
    conv &= np.all(np.isfinite(p), axis=0)
    return Solve(p, rot, rnorm, rho, tau, taut, conv, cond, reach)


def _distance(p, origin):
    return np.sqrt(np.sum((p - origin) ** 2, axis=0))


def _step_pose(p, rot, dx):
    return np.stack([p[i] + dx[i] for i in range(3)]), _rotate(dx[3:], rot)


def newton(
    robot_np,
    l0,
    k,
    p,
    rot,
    n_iter,
    tol,
    increment=None,
    frozen=None,
    l0_before=None,
    factor_before=None,
    with_factor=False,
):
    """`n_iter` (>= 1) Newton iterations on rows from the pose (p (3, S), rot (3, 3, S)),
    moved first by `increment` (6, S) if given (the secant predictor); with `frozen` and
    `l0_before` ((m, S) each), or `frozen` and `factor_before` ((S, 21), the carried Cholesky
    factor), the first iteration is the jump's tangent predictor (see
    `newton_rows.newton_rows`). The reach is measured from p. With `with_factor`: (Solve,
    the packed factor (S, 21) of the last iteration's matrix)."""
    origin = p
    reach = np.zeros(p.shape[1])
    if increment is not None:
        p, rot = _step_pose(p, rot, increment)
        reach = np.maximum(reach, _distance(p, origin))
    ok = diag = factor = None
    for it in range(n_iter):
        if frozen is not None and it == 0 and factor_before is not None:
            # the tangent predictor from the carried factor: only the residual after the jump
            res, _, _, _, _ = _terms(robot_np, l0, k, p, rot, frozen=frozen, with_matrix=False)
            carried = unpack_factor(factor_before)
            dx, ok = cholesky_solve_rows(carried, res), factor_ok(carried)
            diag = [np.abs(carried[j][j]) for j in range(6)]
        else:
            if frozen is not None and it == 0:
                _, h, _, _, _ = _terms(robot_np, l0_before, k, p, rot, frozen=frozen)
                res, _, _, _, _ = _terms(robot_np, l0, k, p, rot, frozen=frozen, with_matrix=False)
            else:
                res, h, _, _, _ = _terms(robot_np, l0, k, p, rot)
            if with_factor and it == n_iter - 1:  # the factor the state carries on
                dx, ok, factor = cholesky_rows_factor(h, res, np)
                diag = [np.abs(factor[j][j]) for j in range(6)]
            else:
                dx, ok, diag = cholesky_step(h, res)
        p, rot = _step_pose(p, rot, [np.where(ok, x, 0.0) for x in dx])
        reach = np.maximum(reach, _distance(p, origin))  # NaN (a lost pose) propagates
    sol = _finish(robot_np, l0, k, p, rot, ok, diag, tol, reach)
    if not with_factor:
        return sol
    return sol, (factor_before if factor is None else pack_factor(factor, np))


def factor_at(robot_np, l0, k, p, rot):
    """`newton_rows.factor_at` in NumPy, sample-first arrays: the packed Cholesky factor
    (S, 21) of the stiffness matrix at the poses (p (S, 3), rot (S, 3, 3))."""
    _, h, _, _, _ = _terms(robot_np, _rows(l0), _rows(k), _rows(p), _rows(rot))
    return pack_factor(cholesky_factor_rows(h, np)[0], np)


def _energy(robot_np, l0, k, p, rot):
    """Potential energy (S,) J at the poses (rows), as `newton_rows._energy`."""
    _, _, rho = cable_rows(robot_np, p, rot, np)
    stretch = np.maximum(rho - l0, 0.0)
    return 0.5 * np.sum(k * stretch * stretch, axis=0) + robot_np.weight * p[2]


def safeguarded(robot_np, l0, k, sol: Solve, tol, max_step, max_rotation, origin) -> Solve:
    """One safeguarded Newton iteration on rows from `sol` (as
    `newton_rows.safeguarded_rows`): the Newton step, or where the matrix is not positive
    definite that of H + mu I; shortened to the trust region (max_step m, max_rotation rad);
    the first of the steps 1, 1/2, 1/4, 1/8 of it that decreases the energy enough (Armijo),
    else the one of least energy. The reach is measured from `origin` (3, S)."""
    p, rot = sol.position, sol.rotation
    res, h, _, _, _ = _terms(robot_np, l0, k, p, rot)
    dx, ok, diag = cholesky_step(h, res)
    r_norm = np.sqrt(sum(x * x for x in res))
    trace = sum(np.abs(h[i][i]) for i in range(6))
    mu = trace / 6.0 + r_norm / max_step
    shifted = [[h[i][j] + mu if i == j else h[i][j] for j in range(6)] for i in range(6)]
    dx_s, ok_s, _ = cholesky_step(shifted, res)
    dx = [np.where(ok, x, np.where(ok_s, y, 0.0)) for x, y in zip(dx, dx_s, strict=True)]
    t_norm = np.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2])
    r_step = np.sqrt(dx[3] * dx[3] + dx[4] * dx[4] + dx[5] * dx[5])
    shrink = np.minimum(
        1.0,
        np.minimum(
            max_step / np.maximum(t_norm, 1e-300), max_rotation / np.maximum(r_step, 1e-300)
        ),
    )
    dx = [np.where(shrink < 1.0, shrink * x, x) for x in dx]
    e0 = _energy(robot_np, l0, k, p, rot)
    slope = sum(r * x for r, x in zip(res, dx, strict=True))  # -dE/ds at s = 0
    trials = []
    for s in BACKTRACK_STEPS:
        pt, rt = _step_pose(p, rot, dx if s == 1.0 else [s * x for x in dx])
        trials.append((pt, rt, _energy(robot_np, l0, k, pt, rt)))
    chosen_p, chosen_r = choose_trial(trials, e0, slope, np)
    reach = np.maximum(sol.reach, _distance(chosen_p, origin))
    return _finish(robot_np, l0, k, chosen_p, chosen_r, ok, diag, tol, reach)


def accepted(sol: Solve, radius):
    """A Newton result that converged without any iterate leaving the trust region."""
    return sol.converged & (sol.reach <= radius)


def _more_iterations(robot_np, l0, k, sol, ok, p_prev, r_prev, n_extra, tol, radius):
    """The engine's stage 2 (`step._more_iterations`) in place: the samples not accepted get
    up to `n_extra` safeguarded iterations, each stopping when accepted; one whose first
    iterations left the trust region starts them again from the previous pose."""
    (idx,) = np.nonzero(~ok & np.all(np.isfinite(p_prev), axis=0))
    if not idx.size:
        return
    sub = sol.take(idx)
    origin = p_prev[:, idx]
    wandered = ~(sub.reach <= radius)
    sub.position[:, wandered] = origin[:, wandered]
    sub.rotation[:, :, wandered] = r_prev[:, :, idx][:, :, wandered]
    sub.reach[wandered] = 0.0
    max_step = 0.25 * radius  # the engine's `_damped_max_step`
    sub_ok = np.zeros(idx.size, bool)
    for _ in range(n_extra):
        (todo,) = np.nonzero(~sub_ok)
        if not todo.size:
            break
        a, b = l0[:, idx][:, todo], k[:, idx][:, todo]
        redo = safeguarded(
            robot_np, a, b, sub.take(todo), tol, max_step, MAX_ROTATION, origin[:, todo]
        )
        sub.put(todo, redo)
        sub_ok[todo] = accepted(redo, radius)
    sol.put(idx, sub)
    ok[idx] = sub_ok


def _descend(robot_np, l0, k, p, rot, tol, radius):
    """The baseline's stand-in for the engine's damped FK from (p, rot) (rows): safeguarded
    iterations (trust region a quarter of `radius`) until converged, at most
    DAMPED_ITERATIONS. Returns the `Solve` (reach from p)."""
    n = p.shape[1]
    ones = [np.ones(n)] * 6
    # copies: the iterations write into the Solve's arrays
    sol = _finish(robot_np, l0, k, p.copy(), rot.copy(), np.zeros(n, bool), ones, tol, np.zeros(n))
    done = np.zeros(n, bool)
    for _ in range(DAMPED_ITERATIONS):
        (todo,) = np.nonzero(~done)
        if not todo.size:
            break
        redo = safeguarded(
            robot_np,
            l0[:, todo],
            k[:, todo],
            sol.take(todo),
            tol,
            0.25 * radius,
            MAX_ROTATION,
            p[:, todo],  # the reach from the start
        )
        sol.put(todo, redo)
        done[todo] = redo.converged
    return sol


def _rescue(robot_np, l0, k, p_prev, r_prev, tol, radius, l0_before, pieces):
    """The baseline's rescue of the samples given (rows): (Solve, ok, found m). From the
    previous pose, or after a jump (`l0_before` not None) along the straight path of the rest
    lengths from l0_before in `pieces` pieces, each from the equilibrium of the piece before,
    as the engine's `_continuation` (ok: every piece converged within `radius` of its start;
    found: the distance from the previous pose of the equilibrium the first failed piece
    reached, NaN if none)."""
    if l0_before is None:
        sol = _descend(robot_np, l0, k, p_prev, r_prev, tol, radius)
        dist = _distance(sol.position, p_prev)
        return sol, sol.converged & (dist <= radius), np.where(sol.converged, dist, np.nan)
    p, rot = p_prev, r_prev
    ok = np.ones(p.shape[1], bool)
    found = np.full(p.shape[1], np.nan)
    sol = None
    for i in range(1, pieces + 1):
        lam = i / pieces
        sol = _descend(robot_np, l0_before + lam * (l0 - l0_before), k, p, rot, tol, radius)
        good = sol.converged & (_distance(sol.position, p) <= radius)
        found = np.where(ok & ~good & sol.converged, _distance(sol.position, p_prev), found)
        keep = ok & good
        p = np.where(keep[None], sol.position, p)
        rot = np.where(keep[None, None], sol.rotation, rot)
        ok = keep
    return sol, ok, found


def equilibrium(robot_np, l0, k, p, rot, tol, n_newton=10, radius=0.2) -> Solve:
    """Equilibria of a batch from the poses given (sample-first arrays): `n_newton` Newton
    iterations, then for the samples they left unconverged up to DAMPED_ITERATIONS
    safeguarded ones with a trust region of radius / 4 m. Returns the sample-first `Solve`."""
    l0, k, p, rot = _rows(l0), _rows(k), _rows(p), _rows(rot)
    with np.errstate(all="ignore"):
        sol = newton(robot_np, l0, k, p, rot, n_newton, tol)
        (miss,) = np.nonzero(~sol.converged)
        if miss.size:
            part = _descend(
                robot_np, l0[:, miss], k[:, miss], p[:, miss], rot[:, :, miss], tol, radius
            )
            sol.put(miss, part)
    return sol.by_sample()


def solve(
    robot_np,
    l0,
    k,
    p_prev,
    r_prev,
    *,
    newton_iterations,
    newton_extra_iterations,
    tol,
    radius,
    jump_pieces,
    increment=None,
    jump_from=None,
    with_factor=False,
):
    """The engine's `step._solve_batch` in NumPy: (Solve, loss reason (S,), found (S,) m,
    rescued (S,) bool), sample-first arrays in and out (l0, k (S, m), p_prev (S, 3), r_prev
    (S, 3, 3), increment (S, 6)). `jump_from` = (l0_before, taut_before) (S, m) each: the rest
    lengths jumped from l0_before, whose equilibrium (with the cables taut_before taut) the
    previous pose is; a third entry, the carried Cholesky factor (S, 21), makes it the tangent
    predictor's matrix. `with_factor`: also the packed factor (S, 21) of stage 1's last
    iteration (the next jump's).

    Stage 1 and stage 2 are the engine's; stage 3, the rescue of the samples still not
    accepted, is the baseline's simpler one (module docstring). A sample none accepts is lost
    (NaN pose and tensions, not converged)."""
    l0, k, p_prev, r_prev = _rows(l0), _rows(k), _rows(p_prev), _rows(r_prev)
    finite = np.all(np.isfinite(p_prev), axis=0)
    if jump_from is None:
        inc = None if increment is None else list(_rows(increment))
        first = newton(
            robot_np, l0, k, p_prev, r_prev, newton_iterations, tol, inc, with_factor=with_factor
        )
    else:
        before, frozen = _rows(jump_from[0]), _rows(jump_from[1])
        carried = jump_from[2] if len(jump_from) > 2 else None
        first = newton(
            robot_np,
            l0,
            k,
            p_prev,
            r_prev,
            1 + newton_iterations,
            tol,
            frozen=frozen,
            l0_before=None if carried is not None else before,
            factor_before=carried,
            with_factor=with_factor,
        )
    sol, factor = first if with_factor else (first, None)
    ok = accepted(sol, radius)
    if newton_extra_iterations > 0:
        _more_iterations(
            robot_np, l0, k, sol, ok, p_prev, r_prev, newton_extra_iterations, tol, radius
        )
    rescued = ~ok & finite
    found = np.full(ok.shape, np.nan)
    (idx,) = np.nonzero(rescued)
    if idx.size:
        part, part_ok, part_found = _rescue(
            robot_np,
            l0[:, idx],
            k[:, idx],
            p_prev[:, idx],
            r_prev[:, :, idx],
            tol,
            radius,
            None if jump_from is None else before[:, idx],
            jump_pieces,
        )
        sol.put(idx, part._replace(reach=_distance(part.position, p_prev[:, idx])))
        ok[idx], found[idx] = part_ok, part_found
    no_eq, fold = int(LossReason.NO_EQUILIBRIUM), int(LossReason.FOLD)
    reason = np.where(~ok & finite, np.where(np.isnan(found), no_eq, fold), 0)
    lost = ~ok
    sol.position[:, lost] = np.nan
    sol.rotation[:, :, lost] = np.nan
    sol.tensions[:, lost] = np.nan
    sol.converged[lost] = False
    out = sol.by_sample(), reason, found, rescued
    return (*out, factor) if with_factor else out
