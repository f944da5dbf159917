"""The equilibrium system of `_system` for a batch of records, in float64 and in `Iv` intervals.

Same equations, unknowns and orientation chart as `_system.System` (docs/certify.md), with a
leading record axis and one layout for every configuration: z = (p (3), g (3), rho (m)) with
all m cables. A slack cable's rho_k is a dummy unknown with the decoupled equation rho_k = 0
(its row of the Jacobian is e_k, its tension is 0): the zeros of this square system in a box
are exactly (zeros of the configuration's own system) x {0}, so a Krawczyk proof for it is a
proof for the configuration's system (Krawczyk's theorem holds for any preconditioner).

The functions take float arrays (the Newton iterations, preconditioners) or `Iv` (the proofs);
the formulas are written once for both. The Jacobian is analytic (checked against the
forward-mode `Jet` Jacobian of `_system` in the tests).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._fastiv import Iv, point, stack, total, where


@dataclasses.dataclass(frozen=True)
class Consts:
    """Robot and chart data of n_rec records (SI units; leading axis: record).

    a, b (m, 3) m: exit and platform points; k (n_rec, m) N/m; quat (n_rec, 4): the float
    unit quaternion of each record's chart R0 (the exact rotation of quat / |quat|); r0, b0,
    c0, weight: R0 (n_rec, 3, 3), R0 b_k (n_rec, m, 3), R0 c (n_rec, 3), mass g (n_rec,) N, in
    float (`_f`) and as enclosures (`_iv`).
    """

    a: np.ndarray
    b: np.ndarray
    k: np.ndarray
    quat: np.ndarray
    r0_f: np.ndarray
    b0_f: np.ndarray
    c0_f: np.ndarray
    weight_f: np.ndarray
    r0_iv: Iv
    b0_iv: Iv
    c0_iv: Iv
    weight_iv: Iv

    @property
    def m(self) -> int:
        return self.a.shape[0]

    def take(self, idx) -> Consts:
        return Consts(
            self.a,
            self.b,
            self.k[idx],
            self.quat[idx],
            self.r0_f[idx],
            self.b0_f[idx],
            self.c0_f[idx],
            self.weight_f[idx],
            self.r0_iv[idx],
            self.b0_iv[idx],
            self.c0_iv[idx],
            self.weight_iv[idx],
        )


def quaternions(r: np.ndarray) -> np.ndarray:
    """Unit quaternions (n, 4) (w, x, y, z) of near-rotations r (n, 3, 3), Shepperd's method
    (the formulas of `_system.quaternion_from_matrix`, vectorised)."""
    tr = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    cands = np.stack([tr, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], axis=1)
    k = np.argmax(cands, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.sqrt(1 + tr) / 2
        x = np.sqrt(1 + 2 * r[:, 0, 0] - tr) / 2
        y = np.sqrt(1 + 2 * r[:, 1, 1] - tr) / 2
        z = np.sqrt(1 + 2 * r[:, 2, 2] - tr) / 2
        q0 = np.stack(
            [
                w,
                (r[:, 2, 1] - r[:, 1, 2]) / (4 * w),
                (r[:, 0, 2] - r[:, 2, 0]) / (4 * w),
                (r[:, 1, 0] - r[:, 0, 1]) / (4 * w),
            ],
            axis=1,
        )
        q1 = np.stack(
            [
                (r[:, 2, 1] - r[:, 1, 2]) / (4 * x),
                x,
                (r[:, 0, 1] + r[:, 1, 0]) / (4 * x),
                (r[:, 0, 2] + r[:, 2, 0]) / (4 * x),
            ],
            axis=1,
        )
        q2 = np.stack(
            [
                (r[:, 0, 2] - r[:, 2, 0]) / (4 * y),
                (r[:, 0, 1] + r[:, 1, 0]) / (4 * y),
                y,
                (r[:, 1, 2] + r[:, 2, 1]) / (4 * y),
            ],
            axis=1,
        )
        q3 = np.stack(
            [
                (r[:, 1, 0] - r[:, 0, 1]) / (4 * z),
                (r[:, 0, 2] + r[:, 2, 0]) / (4 * z),
                (r[:, 1, 2] + r[:, 2, 1]) / (4 * z),
                z,
            ],
            axis=1,
        )
    q = np.choose(k[:, None], [q0, q1, q2, q3])
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def quaternion_matrices(q, one):
    """R (n, 3, 3) of quaternions q (n, 4) / |q| (float or Iv q; `one` = 1.0)."""
    w, x, y, z = (q[:, i] for i in range(4))
    n = (
        w.sqr() + x.sqr() + y.sqr() + z.sqr()
        if isinstance(q, Iv)
        else w * w + x * x + y * y + z * z
    )
    s = 2.0 / n if not isinstance(n, Iv) else point(2.0) / n
    rows = [
        [one - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
        [s * (x * y + w * z), one - s * (x * x + z * z), s * (y * z - w * x)],
        [s * (x * z - w * y), s * (y * z + w * x), one - s * (x * x + y * y)],
    ]
    return stack([stack(row, axis=-1) for row in rows], axis=-2)


def make_consts(a, b, com, mass: float, gravity: float, k, rotation_start) -> Consts:
    """Constants of a batch: a, b (m, 3), com (3,), k (n, m), rotation_start (n, 3, 3)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    com = np.asarray(com, dtype=float)
    quat = quaternions(np.asarray(rotation_start, dtype=float))
    r0_f = quaternion_matrices(quat, 1.0)
    r0_iv = quaternion_matrices(Iv(quat), 1.0)
    n = quat.shape[0]
    b0_f = np.einsum("nij,kj->nki", r0_f, b)
    c0_f = r0_f @ com
    b0_iv = total(r0_iv[:, None, :, :] * b[None, :, None, :], axis=-1)
    c0_iv = total(r0_iv * com[None, None, :], axis=-1)
    w = point(float(mass)) * float(gravity)
    return Consts(
        a,
        b,
        np.asarray(k, dtype=float),
        quat,
        r0_f,
        b0_f,
        c0_f,
        np.full(n, float(mass) * float(gravity)),
        r0_iv,
        b0_iv,
        c0_iv,
        Iv(np.full(n, w.lo), np.full(n, w.hi)),
    )


# -- 3-vector helpers (last axis, or `axis`) ----------------------------------------------
def _c(x, i, axis=-1):
    return x[(Ellipsis, i) + (slice(None),) * (-1 - axis)]


def dot3(x, y, axis: int = -1):
    return (
        _c(x, 0, axis) * _c(y, 0, axis)
        + _c(x, 1, axis) * _c(y, 1, axis)
        + _c(x, 2, axis) * _c(y, 2, axis)
    )


def sqnorm3(x):
    if isinstance(x, Iv):
        return x[..., 0].sqr() + x[..., 1].sqr() + x[..., 2].sqr()
    return x[..., 0] * x[..., 0] + x[..., 1] * x[..., 1] + x[..., 2] * x[..., 2]


def cross3(x, y, axis: int = -1):
    x0, x1, x2 = (_c(x, i, axis) for i in range(3))
    y0, y1, y2 = (_c(y, i, axis) for i in range(3))
    return stack([x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0], axis=axis)


def _cayley_parts(g):
    gg = sqnorm3(g)
    f = 2.0 / (gg + 1.0) if not isinstance(gg, Iv) else point(2.0) / (gg + 1.0)
    return gg, f


def cayley_apply(g, v, gg, f):
    """C(g) v = v + f (g x v + g (g.v) - (g.g) v); g (..., 3), v (..., 3), gg, f (...)."""
    w = cross3(g, v) + g * dot3(g, v)[..., None] - v * gg[..., None]
    return v + w * f[..., None], w


def cayley_jacobian(g, v, w, f):
    """d(C(g) v)/dg (..., 3, 3) = f (-[v]x + (g.v) I + g v^T - 2 v g^T) - f^2 w g^T."""
    gv = dot3(g, v)
    base = g[..., :, None] * v[..., None, :] - (v[..., :, None] * g[..., None, :]) * 2.0
    v0, v1, v2 = v[..., 0], v[..., 1], v[..., 2]
    # (g.v) I - [v]x
    extra = stack(
        [
            stack([gv, v2, -v1], -1),
            stack([-v2, gv, v0], -1),
            stack([v1, -v0, gv], -1),
        ],
        -2,
    )
    return (base + extra) * f[..., None, None] - (w[..., :, None] * g[..., None, :]) * (f * f)[
        ..., None, None
    ]


class _Out:
    """A preallocated float or interval array filled block by block."""

    def __init__(self, shape, iv: bool):
        self.iv = iv
        self.lo = np.zeros(shape)
        self.hi = np.zeros(shape) if iv else self.lo

    def __setitem__(self, idx, v) -> None:
        if isinstance(v, Iv):
            self.lo[idx] = v.lo
            self.hi[idx] = v.hi
        else:
            self.lo[idx] = v
            if self.iv:
                self.hi[idx] = v

    def value(self):
        return Iv(self.lo, self.hi) if self.iv else self.lo


def cable_parts(cons: Consts, z, b0):
    """The pose's shared terms for the platform points b0 (R0 b_k, float or Iv): g, g.g,
    f = 2 / (1 + g.g), C(g) b0, its w (`cayley_apply`), A - p and d = A_k - B_k (n, m, 3)."""
    p, g = z[:, 0:3], z[:, 3:6]
    gg, f = _cayley_parts(g)
    rb, wb = cayley_apply(g[:, None, :], b0, gg[:, None], f[:, None])
    ap = cons.a[None] - p[:, None, :]
    return g, gg, f, rb, wb, ap, ap - rb


def _parts(cons: Consts, z, l0, taut):
    iv = isinstance(z, Iv) or isinstance(l0, Iv)
    b0 = cons.b0_iv if iv else cons.b0_f
    c0 = cons.c0_iv if iv else cons.c0_f
    w = cons.weight_iv if iv else cons.weight_f
    rho = z[:, 6:]
    g, gg, f, rb, wb, ap, d = cable_parts(cons, z, b0)
    rc, wc = cayley_apply(g, c0, gg, f)
    rho_s = where(taut, rho, 1.0)
    kl = l0 * cons.k
    t = where(taut, cons.k - kl / rho_s, 0.0)
    return locals()  # the shared terms, by name


def residual(cons: Consts, z, l0, taut: np.ndarray):
    """F (n_rec, 6 + m): force (N), moment about p (N m), inverse kinematics (m^2) (taut
    cables) or rho_k (slack). z (n_rec, 6 + m), l0 (n_rec, m), taut (n_rec, m) bool."""
    return _residual(_parts(cons, z, l0, taut), taut)


def jacobian(cons: Consts, z, l0, taut: np.ndarray):
    """dF/dz (n_rec, 6 + m, 6 + m), enclosing the Jacobian over z and l0 for Iv inputs."""
    return _jacobian(_parts(cons, z, l0, taut), taut)


def residual_jacobian(cons: Consts, z, l0, taut: np.ndarray):
    """(F, dF/dz) from one evaluation of the shared terms."""
    q = _parts(cons, z, l0, taut)
    f = _residual(q, taut)
    return f, _jacobian(q, taut)


def _residual(q, taut):
    t, d, rb, ap, rc, w = q["t"], q["d"], q["rb"], q["ap"], q["rc"], q["w"]
    n_rec, m = taut.shape
    out = _Out((n_rec, 6 + m), q["iv"])
    force = total(d * t[..., None], axis=1)
    q["mo"] = mo = cross3(rb, ap)
    moment = total(mo * t[..., None], axis=1)
    out[:, 0:2] = force[:, 0:2]
    out[:, 2] = force[:, 2] - w
    out[:, 3] = moment[:, 0] - rc[:, 1] * w
    out[:, 4] = moment[:, 1] + rc[:, 0] * w
    out[:, 5] = moment[:, 2]
    rho_s = q["rho_s"]
    r2 = rho_s.sqr() if isinstance(rho_s, Iv) else rho_s * rho_s
    out[:, 6:] = where(taut, r2 - sqnorm3(d), q["rho"])
    return out.value()


def _jacobian(q, taut):
    t, d, rb, ap, g, f, w = q["t"], q["d"], q["rb"], q["ap"], q["g"], q["f"], q["w"]
    n_rec, m = taut.shape
    n = 6 + m
    out = _Out((n_rec, n, n), q["iv"])
    rho_s = q["rho_s"]
    r2 = rho_s.sqr() if isinstance(rho_s, Iv) else rho_s * rho_s
    dt = where(taut, q["kl"] / r2, 0.0)  # d t_k / d rho_k
    db = cayley_jacobian(g[:, None, :], q["b0"], q["wb"], f[:, None])  # (n, m, 3, 3)
    dc = cayley_jacobian(g, q["c0"], q["wc"], f)  # (n, 3, 3)
    tt = t[..., None, None]
    # force rows: d/dp = -(sum t) I, d/dg = -sum t D_k, d/drho_k = t'_k d_k
    tsum = -total(t, axis=1)
    for i in range(3):
        out[:, i, i] = tsum
    out[:, 0:3, 3:6] = -total(db * tt, axis=1)
    out[:, 0:3, 6:] = (d * dt[..., None]).swapaxes(1, 2)
    # moment rows: d/dp = -[sum t rb]x, d/dg = gravity - sum t [ap]x D_k, d/drho = t' rb x ap
    srb = total(rb * t[..., None], axis=1)
    out[:, 3, 1], out[:, 3, 2] = srb[:, 2], -srb[:, 1]
    out[:, 4, 0], out[:, 4, 2] = -srb[:, 2], srb[:, 0]
    out[:, 5, 0], out[:, 5, 1] = srb[:, 1], -srb[:, 0]
    jmg = total(cross3(ap[..., :, None], db, axis=-2) * tt, axis=1)
    out[:, 3, 3:6] = -(dc[:, 1, :] * w[:, None]) - jmg[:, 0, :]
    out[:, 4, 3:6] = dc[:, 0, :] * w[:, None] - jmg[:, 1, :]
    out[:, 5, 3:6] = -jmg[:, 2, :]
    mo = q["mo"] if "mo" in q else cross3(rb, ap)
    out[:, 3:6, 6:] = (mo * dt[..., None]).swapaxes(1, 2)
    # inverse kinematics rows (slack: e_k)
    tm = taut[..., None]
    out[:, 6:, 0:3] = where(tm, d * 2.0, 0.0)
    out[:, 6:, 3:6] = where(tm, total(d[..., :, None] * db, axis=2) * 2.0, 0.0)
    k = np.arange(m)
    out[:, 6 + k, 6 + k] = where(taut, rho_s * 2.0, 1.0)
    return out.value()


def slope_terms(cons: Consts, z: Iv, l0: Iv, vel: Iv, taut: np.ndarray):
    """Pieces of phi_k' = grad_z psi_k . dz/ds + d psi_k / ds over a box, for every cable.

    Returns (b, grad_p, grad_g, direct): b (n_rec, 6 + m) = -dF/dl0 . V (so that
    J dz/ds = b), grad_p / grad_g (n_rec, m, 3) the gradients of psi_k in p and g, direct
    (n_rec, m) = -2 l0_k V_k. vel: V = d l0 / ds (n_rec, m)."""
    q = _parts(cons, z, l0, taut)
    d, rb, ap, g, f = q["d"], q["rb"], q["ap"], q["g"], q["f"]
    n_rec, m = taut.shape
    coef = where(taut, (cons.k * vel) / q["rho_s"], 0.0)  # = -(d t_k / d l0_k) V_k
    mo = cross3(rb, ap)
    out = _Out((n_rec, 6 + m), True)
    out[:, 0:3] = total(d * coef[..., None], axis=1)
    out[:, 3:6] = total(mo * coef[..., None], axis=1)
    db = cayley_jacobian(g[:, None, :], q["b0"], q["wb"], f[:, None])
    grad_p = d * -2.0
    grad_g = total(d[..., :, None] * db, axis=2) * -2.0
    direct = (l0 * vel) * -2.0
    return out.value(), grad_p, grad_g, direct


def psi(cons: Consts, z, l0):
    """Event functions psi_k = |A_k - B_k|^2 - l0_k^2 (n_rec, m) m^2 of every cable."""
    iv = isinstance(z, Iv) or isinstance(l0, Iv)
    d = cable_parts(cons, z, cons.b0_iv if iv else cons.b0_f)[-1]
    l2 = l0.sqr() if isinstance(l0, Iv) else l0 * l0
    return sqnorm3(d) - l2


def rotation(cons: Consts, g):
    """R = C(g) R0 (n_rec, 3, 3) for g (n_rec, 3) (float or Iv)."""
    iv = isinstance(g, Iv)
    r0 = cons.r0_iv if iv else cons.r0_f
    gg, f = _cayley_parts(g)
    cols = r0.swapaxes(1, 2)  # (n, 3 columns, 3)
    rc, _ = cayley_apply(g[:, None, :], cols, gg[:, None], f[:, None])
    return rc.swapaxes(1, 2)


def pose_point(cons: Consts, position, rotation_m, taut):
    """z (n_rec, 6 + m) at float poses: p, the chart's g of R R0^T, rho_k = |A_k - B_k|."""
    rel = np.asarray(rotation_m) @ np.swapaxes(cons.r0_f, 1, 2)
    v = np.stack(
        [rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]],
        axis=1,
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        g = v / (1.0 + rel[:, 0, 0] + rel[:, 1, 1] + rel[:, 2, 2])[:, None]
    p = np.asarray(position, dtype=float)
    rho = np.sqrt(sqnorm3(cable_parts(cons, np.concatenate([p, g], 1), cons.b0_f)[-1]))
    return np.concatenate([p, g, np.where(taut, rho, 0.0)], axis=1)


def solve_rows(jac: np.ndarray, f: np.ndarray) -> np.ndarray:
    """jac^-1 f for every row (n, k, k), (n, k); NaN in the rows where jac is singular."""
    with np.errstate(all="ignore"):
        try:
            return np.linalg.solve(jac, f[..., None])[..., 0]
        except np.linalg.LinAlgError:
            step = np.full_like(f, np.nan)
            for i in range(f.shape[0]):
                try:
                    step[i] = np.linalg.solve(jac[i], f[i])
                except np.linalg.LinAlgError:
                    pass
            return step


def iterate_rows(x0, iters: int, step):
    """Iterate x <- step(rows, x[rows]) on the rows not yet done: step returns (new x of the
    rows, done (rows,)); a row stops when done or not finite. Returns (x, ok): ok where it
    was done and everything is finite."""
    x = np.array(x0, dtype=float)
    ok = np.zeros(x.shape[0], dtype=bool)
    active = np.arange(x.shape[0])
    for _ in range(iters):
        if active.size == 0:
            break
        xa, done = step(active, x[active])
        x[active] = xa
        ok[active[done]] = True
        active = active[~done & np.all(np.isfinite(xa), axis=1)]
    return x, ok & np.all(np.isfinite(x), axis=1)


def newton(cons: Consts, l0, z0, taut, iters: int = 8, tol: float = 1e-13):
    """Batched float Newton for F(., l0) = 0 from z0 (n_rec, 6 + m).

    Returns (z, ok): ok where the last step was below tol (relative) and everything finite.
    """

    def step(active, za):
        f, jac = residual_jacobian(cons.take(active), za, l0[active], taut[active])
        st = solve_rows(jac, f)
        finite = np.all(np.isfinite(st), axis=1)
        z = np.where(finite[:, None], za - st, np.nan)
        size = np.max(np.abs(st), axis=1)
        return z, finite & (size <= tol * np.maximum(1.0, np.max(np.abs(z), axis=1)))

    return iterate_rows(z0, iters, step)
