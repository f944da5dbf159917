"""A jump of the rest lengths proven by strong monotonicity, without locating its events.

The equilibria of the model are the critical points of the potential energy (cables and
gravity) in the pose chart x = (p, g) of `_fastsys` (R = C(g) R0):

    V(x; l0) = sum_k K_k / 2 max(rho_k(x) - l0_k, 0)^2 + W (p_z + (C(g) c0)_z),

and G = grad_x V is zero exactly where the wrench on the platform is zero: G = -(f, T^T m)
for the force f and the moment m about p of `_fastsys.residual`, T = 2 / (1 + g.g) (I + [g]x)
the chart's angular velocity per dg, which is invertible. V is C^1 with a Lipschitz gradient
(max(s, 0)^2 is C^1), so along any segment its Hessian exists almost everywhere and

    <G(x1) - G(x2), x1 - x2> = int_0^1 (x1 - x2)^T H(z(s)) (x1 - x2) ds,
    H = sum_k [K_k 1[s_k > 0] grad rho_k grad rho_k^T + tau_k hess rho_k] + W hess (C(g) c0)_z.

A cable's elastic term K_k 1[s_k > 0] grad rho grad rho^T is positive semidefinite whatever
the cable's state, so H is at least the matrix Q in which that term is kept only for the
cables proven taut over a box (a cable at its kink contributes nothing to Q and cannot make
it worse; this is what a Krawczyk box over a configuration change cannot express, see
docs/certify.md). With a float matrix P and y = P^{-T} (x - c), if every symmetric matrix
P Q P^T over a convex box U has its eigenvalues >= mu > 0, then on U

    <G(x1) - G(x2), x1 - x2> >= mu |y1 - y2|^2       (strong monotonicity),

so G(., l0) has at most one zero in U, and one in the ball |y| <= r around c whenever
|P G(c, l0)| < mu r and that ball lies in U (on its sphere <P G, y> >= mu r^2 - |P G(c)| r
> 0, and a continuous field pointing outward on a sphere has a zero inside: Brouwer).

A jump l0(lam) = l0_before + lam (l0_start - l0_before) is covered by pieces [lam_a, lam_b]
with the centre c(lam) moving on the chord between float equilibria at the ends. For every
lam of the piece, |P G(c(lam), l0(lam))| is bounded by the mean-value form in lam (G is
Lipschitz, so G(c(lam)) - G(c(lam_m)) lies in (lam - lam_m) times the hull of its
derivative, d/dlam G = H c' + dG/dl0 l0', a kink cable's elastic term taken over [0, K]).
So each lam of the piece has exactly one equilibrium in U, within r of c(lam), and these form
a continuous branch (strong monotonicity: |x*(l1) - x*(l2)| is bounded by the change of G
between l1 and l2 over mu). Consecutive pieces are chained by a tight box at the common lam
(the ball |y| <= |P G(x_node)| / mu around the float node) inside both U's, and the chain
starts from the unique equilibrium before the jump in the first U (which holds the float
pose before the jump, its configuration proven to be `taut_before`). Hence the branch from
lam = 0 to 1 is the model's continuation, and the tight box at lam = 1 encloses its end,
whose configuration is proven from the signs of the stretches over that box. Events on the
way (cables becoming taut or slack) are neither located nor needed.

What this cannot prove (a piece whose Q is not proven positive definite: too few cables
proven taut, or a box too wide; a float equilibrium not found) is left to the event-locating
cover of `_fast`. Everything here is float64 `Iv` arithmetic with outward rounding; the
square root is correctly rounded in IEEE arithmetic like + - * /, and is widened the same way.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._fastiv import Iv, concat, dn, matmul_upper, point_times, total, up, up_nonneg
from ._fastsys import (
    Consts,
    _Out,
    cable_parts,
    cayley_apply,
    cayley_jacobian,
    cross3,
    dot3,
    iterate_rows,
    solve_rows,
    sqnorm3,
)

DEFAULT_MONO = {
    "pieces": 4,  # equal pieces of [0, 1] to start with
    "kink_width": 1.0 / 1024,  # the piece around a float configuration change
    "split_rounds": 4,  # rounds of splitting at float configuration changes
    "newton_iterations": 8,  # float semismooth Newton per node (at most)
    "radius_factor": 1.5,  # first try of r: this times the residual bound
    # the records left are tried once more with finer pieces (None: not)
    "retry": {"pieces": 16, "kink_width": 1.0 / 4096, "split_rounds": 8},
}


_EZ = np.array([0.0, 0.0, 1.0])  # up: gravity acts along -z


def _sqrt(x):
    """Square root (float, or Iv with outward rounding; negative lower bounds clipped)."""
    if not isinstance(x, Iv):
        return np.sqrt(x)
    return Iv(np.maximum(dn(np.sqrt(np.maximum(x.lo, 0.0))), 0.0), up(np.sqrt(x.hi)))


def _pos(x):
    """max(x, 0)."""
    if isinstance(x, Iv):
        return Iv(np.maximum(x.lo, 0.0), np.maximum(x.hi, 0.0))
    return np.maximum(x, 0.0)


def cayley_second(g, v, w, f, d):
    """S = sum_i d_i d^2 (C(g) v)_i / dg^2 (..., 3, 3), C(g) v = v + f a, f = 2 / (1 + g.g),
    a = w (from `cayley_apply`):

    S = f (d v^T + v d^T) - 2 f (d.v) I - f^2 (g al^T + al g^T) + be (2 f^3 g g^T - f^2 I),
    al = A^T d = v x d + (g.v) d + (g.d) v - 2 (v.d) g,  be = d.a."""
    gv, gd, vd = dot3(g, v), dot3(g, d), dot3(v, d)
    al = cross3(v, d) + d * gv[..., None] + v * gd[..., None] - g * (vd * 2.0)[..., None]
    be = dot3(d, w)
    f2 = f * f
    f3 = f2 * f

    def outer(x, y):
        return x[..., :, None] * y[..., None, :]

    sym = outer(d, v) + outer(v, d)
    mix = outer(g, al) + outer(al, g)
    diag = vd * (f * 2.0) + be * f2  # the multiple of I
    out = sym * f[..., None, None] - mix * f2[..., None, None]
    out = out + outer(g, g) * ((be * f3) * 2.0)[..., None, None]
    eye = np.eye(3)
    return out - diag[..., None, None] * eye


@dataclasses.dataclass
class Terms:
    """The shared terms of G and H at x (n, 6) (float or Iv) and l0 (n, m)."""

    d: object  # (n, m, 3) A_k - B_k
    rho: object  # (n, m)
    s: object  # (n, m) stretch rho - l0
    t: object  # (n, m) tension / rho = K max(1 - l0 / rho, 0)
    db: object  # (n, m, 3, 3) d(C(g) b0_k)/dg
    hg: object  # (n, m, 3) db^T d
    dc: object  # (n, 3, 3) d(C(g) c0)/dg
    g: object
    f: object
    wb: object
    wc: object
    b0: object
    c0: object
    w: object  # weight (n,)


def terms(cons: Consts, x, l0) -> Terms:
    iv = isinstance(x, Iv) or isinstance(l0, Iv)
    b0 = cons.b0_iv if iv else cons.b0_f
    c0 = cons.c0_iv if iv else cons.c0_f
    w = cons.weight_iv if iv else cons.weight_f
    g, gg, f, _, wb, _, d = cable_parts(cons, x, b0)
    _, wc = cayley_apply(g, c0, gg, f)
    rho = _sqrt(sqnorm3(d))
    s = rho - l0
    t = _pos(1.0 - l0 / rho) * cons.k
    db = cayley_jacobian(g[:, None, :], b0, wb, f[:, None])
    hg = total(d[..., :, None] * db, axis=2)
    dc = cayley_jacobian(g, c0, wc, f)
    return Terms(d, rho, s, t, db, hg, dc, g, f, wb, wc, b0, c0, w)


def gradient(q: Terms):
    """G = grad_x V (n, 6): (-sum t d + W e_z, -sum t D^T d + W d(C c0)_z/dg)."""
    tt = q.t[..., None]
    gp = -total(q.d * tt, axis=1)
    gr = -total(q.hg * tt, axis=1)
    out = _Out(gp.shape[:1] + (6,), isinstance(gp, Iv))
    out[:, 0:2] = gp[:, 0:2]
    out[:, 2] = gp[:, 2] + q.w
    for i in range(3):
        out[:, 3 + i] = gr[:, i] + q.w * q.dc[:, 2, i]
    return out.value()


def _h(q: Terms):
    """h_k = M_k^T d_k = (d_k, D_k^T d_k) (n, m, 6), grad rho_k = -h_k / rho_k."""
    return concat([q.d, q.hg], -1)


def elastic(q: Terms, k, lower: bool):
    """K 1[s > 0]: exact where the sign of s is proven; [0, K] (lower: 0) where it is not."""
    if not isinstance(q.s, Iv):
        return np.where(q.s > 0, k, 0.0)
    sure = q.s.lo > 0
    maybe = q.s.hi > 0
    lo = np.where(sure, k, 0.0)
    hi = lo if lower else np.where(maybe, k, 0.0)
    return Iv(lo, hi)


def along_chord(q_hull: Terms, s_mid, k, cdot, l0dot, half: float) -> Terms:
    """q_hull with the stretches (and tensions) enclosed by the mean-value form along the
    path instead: s(c(lam) + xi, l0(lam)) in s(c_m + xi, l0(lam_m)) + (lam - lam_m) ds/dlam,
    ds/dlam = grad rho . c' - l0' = -h . c' / rho - l0' over the hull (s_mid: the stretches
    over the box at lam_m). The path's own motion and the rest lengths' then cancel, which
    the box of rest lengths over a whole piece does not see; both enclosures are kept."""
    h = _h(q_hull)
    ds = -(total(h * cdot[:, None, :], axis=-1) / q_hull.rho) - l0dot
    half = np.broadcast_to(np.asarray(half, dtype=float), ds.shape[:1])
    lam = Iv(-half, half)[:, None]
    s = (s_mid + lam * ds).intersect(q_hull.s)
    t = _pos(s / q_hull.rho) * k
    t = t.intersect(q_hull.t)
    return dataclasses.replace(q_hull, s=s, t=t)


def hessian(q: Terms, e):
    """sum_k [e_k grad rho grad rho^T + tau_k hess rho_k] + W hess (C(g) c0)_z (n, 6, 6), with
    the elastic coefficients e (n, m) given: `elastic(q, k, lower=False)` gives H (float at a
    point, or an enclosure over a box), `lower=True` the matrix Q below H over the box."""
    r2 = q.rho * q.rho if not isinstance(q.rho, Iv) else q.rho.sqr()
    a = (e - q.t) / r2  # (n, m)
    h = _h(q)
    out = total((h * a[..., None])[..., :, None] * h[..., None, :], axis=1)
    t = q.t
    tsum = total(t, axis=1)
    # t M^T M: [[sum t I, sum t D], [sum t D^T, sum t D^T D]] and - t S (g block), + W S_c
    tdb = total(q.db * t[..., None, None], axis=1)
    dtd = total(
        total(q.db[..., :, :, None] * q.db[..., :, None, :], axis=2) * t[..., None, None], axis=1
    )
    s_b = cayley_second(q.g[:, None, :], q.b0, q.wb, q.f[:, None], q.d)
    s_c = cayley_second(q.g, q.c0, q.wc, q.f, np.broadcast_to(_EZ, q.g.shape))
    gg_block = dtd - total(s_b * t[..., None, None], axis=1) + s_c * q.w[:, None, None]
    eye = np.eye(3)
    blocks = [[tsum[:, None, None] * eye, tdb], [tdb.swapaxes(1, 2), gg_block]]
    add = concat([concat(blocks[0], -1), concat(blocks[1], -1)], -2)
    return out + add


def chord_derivative(q: Terms, k, cdot, l0dot):
    """d/dlam G(c(lam), l0(lam)) = H c' + dG/dl0 l0' over the box (Iv (n, 6)).

    Per cable: [e (h.c' / rho^2 + l0' / rho) - t h.c' / rho^2] h + t (M^T M - S) c', with
    e = K 1[s > 0] over [0, K] where the sign is not proven; plus W S_c c' (g block)."""
    e = elastic(q, k, lower=False)
    h = _h(q)
    r2 = q.rho.sqr()
    hc = total(h * cdot[:, None, :], axis=-1)  # (n, m)
    coef = e * (hc / r2 + l0dot / q.rho) - q.t * hc / r2
    out = total(h * coef[..., None], axis=1)
    cp, cg = cdot[:, None, 0:3], cdot[:, None, 3:6]
    u = total(q.db * cg[..., None, :], axis=-1) + cp  # M c' (n, m, 3)
    dtu = total(q.db * u[..., :, None], axis=-2)  # D^T u
    s_b = cayley_second(q.g[:, None, :], q.b0, q.wb, q.f[:, None], q.d)
    sbc = total(s_b * cg[..., None, :], axis=-1)
    tt = q.t[..., None]
    geo = concat([u * tt, (dtu - sbc) * tt], -1)
    out = out + total(geo, axis=1)
    s_c = cayley_second(q.g, q.c0, q.wc, q.f, np.broadcast_to(_EZ, q.g.shape))
    grav = total(s_c * cdot[:, None, 3:6], axis=-1) * q.w[:, None]
    zeros = Iv(np.zeros(grav.shape))
    return out + concat([zeros, grav], -1)


# -- the proof -----------------------------------------------------------------------------
def _norm_upper(x: Iv) -> np.ndarray:
    """An upper bound of max |v|_2 over the interval vectors x (n, k)."""
    mag = x.mag()
    sq = up_nonneg(mag * mag)
    return up_nonneg(np.sqrt(matmul_upper(sq, np.ones((sq.shape[-1], 1)))[..., 0]))


def _column_norms(pm: np.ndarray) -> np.ndarray:
    """Upper bounds (n, 6) of |P[:, i]|_2: the half-widths of the ball |y| <= 1, x = P^T y."""
    sq = up_nonneg(pm * pm).swapaxes(1, 2)
    return up_nonneg(np.sqrt(matmul_upper(sq, np.ones((sq.shape[-1], 1)))[..., 0]))


def _min_eigen(a: Iv) -> np.ndarray:
    """A lower bound (n,) of the eigenvalues of the symmetric part of every matrix in a
    (n, k, k): Gershgorin, off-diagonal magnitudes of (A + A^T) / 2 bounded by the mean of
    |a_ij| and |a_ji|."""
    mag = a.mag()
    k = mag.shape[-1]
    off = up_nonneg(mag + mag.swapaxes(1, 2))
    off[:, np.arange(k), np.arange(k)] = 0.0
    rows = matmul_upper(off, np.ones((k, 1)))[..., 0] * 0.5  # exact halving
    diag = a.lo[:, np.arange(k), np.arange(k)]
    return np.min(dn(diag - rows), axis=1)


def _box(centre, rad):
    """The box centre +- rad (centre: float or Iv (n, 6); rad (n, 6) >= 0), rounded outward."""
    lo = centre.lo if isinstance(centre, Iv) else centre
    hi = centre.hi if isinstance(centre, Iv) else centre
    return Iv(dn(lo - rad), up(hi + rad))


def _inside(inner: Iv, outer: Iv) -> np.ndarray:
    return np.all((outer.lo < inner.lo) & (inner.hi < outer.hi), axis=-1)


def _float_newton(cons: Consts, l0, x0, iters: int):
    """Semismooth Newton on G(., l0) = 0 in float (H with K 1[s > 0] at the iterate)."""
    return iterate_rows(x0, iters, lambda rows, x: _newton_step(cons.take(rows), l0[rows], x))


def _newton_step(cons: Consts, l0, x):
    """One step (at most STEP_CAP long) and where it was below 1e-14 relative."""
    q = terms(cons, x, l0)
    step = solve_rows(hessian(q, elastic(q, cons.k, lower=False)), gradient(q))
    with np.errstate(all="ignore"):
        step = step * np.minimum(1.0, STEP_CAP / np.max(np.abs(step), axis=1))[:, None]
    x = x - step
    done = np.max(np.abs(step), axis=1) <= 1e-14 * np.maximum(1.0, np.max(np.abs(x), axis=1))
    return x, done


def _precond(h0: np.ndarray):
    """P = L^-1 with H0 = L L^T (float), and where H0 is not positive definite."""
    bad = ~np.all(np.isfinite(h0), axis=(1, 2))
    h0 = np.where(bad[:, None, None], np.eye(6), h0)
    with np.errstate(all="ignore"):
        lam = np.linalg.eigvalsh(0.5 * (h0 + h0.swapaxes(1, 2)))
    bad |= ~(lam[:, 0] > 1e-12 * np.maximum(lam[:, -1], 1e-300))
    h0 = np.where(bad[:, None, None], np.eye(6), h0)
    low = np.linalg.cholesky(0.5 * (h0 + h0.swapaxes(1, 2)))
    return np.linalg.inv(low), bad


@dataclasses.dataclass
class MonoResult:
    ok: np.ndarray  # (n,) the jump proven: the branch from the equilibrium before to lam = 1
    why: np.ndarray  # (n,) object: why not
    end: Iv  # (n, 6) enclosure of the pose (p, g) at lam = 1
    x_end: np.ndarray  # (n, 6) float pose at lam = 1
    taut_end: np.ndarray  # (n, m) configuration proven at lam = 1
    pieces: np.ndarray  # (n,) pieces used


def _locate(cons, path, r, a, b, xa, xb, sa, sb, change, its, tol):
    """Float lam (k,) where the first changing cable's stretch crosses zero on the float
    branch between a and b (Illinois regula falsi, to a bracket narrower than tol)."""
    with np.errstate(all="ignore"):
        at = a[:, None] + (b - a)[:, None] * (sa / (sa - sb))
    cable = np.argmin(np.where(change, at, np.inf), axis=1)
    k = np.arange(r.size)
    fa, fb = sa[k, cable], sb[k, cable]
    lo, hi, xlo, xhi = a.copy(), b.copy(), xa.copy(), xb.copy()
    ok = np.ones(r.size, dtype=bool)
    side = np.zeros(r.size)
    c_r, p_r = cons.take(r), path.take(r)
    for _ in range(8):
        act = np.flatnonzero(ok & (hi - lo > tol))
        if act.size == 0:
            break
        with np.errstate(all="ignore"):
            lam = lo[act] + (hi[act] - lo[act]) * (fa[act] / (fa[act] - fb[act]))
        width = hi[act] - lo[act]
        lam = np.clip(lam, lo[act] + 0.05 * width, hi[act] - 0.05 * width)
        frac = ((lam - lo[act]) / width)[:, None]
        guess = xlo[act] + frac * (xhi[act] - xlo[act])
        c_a = c_r.take(act)
        l0 = p_r.take(act).float(lam)
        x, conv = _float_newton(c_a, l0, guess, its)
        f = terms(c_a, x, l0).s[np.arange(act.size), cable[act]]
        ok[act[~conv]] = False
        left = np.sign(f) == np.sign(fa[act])  # the crossing is to the right of lam
        i_l, i_r = act[left], act[~left]
        lo[i_l], fa[i_l], xlo[i_l] = lam[left], f[left], x[left]
        fb[i_l] *= np.where(side[i_l] == 1, 0.5, 1.0)
        side[i_l] = 1
        hi[i_r], fb[i_r], xhi[i_r] = lam[~left], f[~left], x[~left]
        fa[i_r] *= np.where(side[i_r] == -1, 0.5, 1.0)
        side[i_r] = -1
    return 0.5 * lo + 0.5 * hi, ok


def _pieces(cons: Consts, path, x_before, opts):
    """Float nodes of the branch and the pieces between them, as rows sorted by (record,
    lam): uniform pieces, then each piece whose float end configurations differ is split
    around the linear estimate of the first change, the piece holding it `kink_width` long.
    Returns (rec, lam_a, lam_b, xa, xb, converged per record). Nothing here is proven."""
    n = x_before.shape[0]
    npc = int(opts["pieces"])
    its = int(opts["newton_iterations"])
    lams = np.arange(npc + 1) / npc
    nodes = np.empty((npc + 1, n, 6))
    conv = np.ones(n, dtype=bool)
    x = x_before
    for j, lam in enumerate(lams):
        x, c = _float_newton(cons, path.float(np.full(n, lam)), x, its)
        nodes[j] = x
        conv &= c
    rec = np.tile(np.arange(n), npc)
    la, lb = np.repeat(lams[:-1], n), np.repeat(lams[1:], n)
    xa, xb = nodes[:-1].reshape(-1, 6), nodes[1:].reshape(-1, 6)
    final = np.zeros(rec.size, dtype=bool)
    w = float(opts["kink_width"])
    for _ in range(int(opts["split_rounds"])):
        sa = terms(cons.take(rec), xa, path.take(rec).float(la)).s
        sb = terms(cons.take(rec), xb, path.take(rec).float(lb)).s
        change = ((sa > 0) != (sb > 0)) & ~final[:, None]
        split = np.any(change, axis=1) & (lb - la > w * 1.000001)
        final |= np.any(change, axis=1) & ~split
        if not split.any():
            break
        r = rec[split]
        a, b = la[split], lb[split]
        xs_a, xs_b = xa[split], xb[split]
        star, ok_star = _locate(
            cons, path, r, a, b, xs_a, xs_b, sa[split], sb[split], change[split], its, 0.1 * w
        )
        conv[r[~ok_star]] = False
        l1 = np.maximum(star - 0.5 * w, a)
        l2 = np.minimum(l1 + w, b)
        l1 = np.maximum(l2 - w, a)
        new_l = np.concatenate([l1, l2])
        new_r = np.concatenate([r, r])
        frac = ((new_l - np.concatenate([a, a])) / np.concatenate([b - a, b - a]))[:, None]
        guess = np.concatenate([xs_a, xs_a]) + frac * np.concatenate([xs_b - xs_a, xs_b - xs_a])
        xn, cn_ = _float_newton(cons.take(new_r), path.take(new_r).float(new_l), guess, its)
        conv[new_r[~cn_]] = False
        x1, x2 = xn[: r.size], xn[r.size :]
        # [a, l1], [l1, l2] (the change, final), [l2, b]; empty ones dropped
        keep = ~split
        parts = [
            (rec[keep], la[keep], lb[keep], xa[keep], xb[keep], final[keep]),
            (r, a, l1, xs_a, x1, np.zeros(r.size, bool)),
            (r, l1, l2, x1, x2, np.ones(r.size, bool)),
            (r, l2, b, x2, xs_b, np.zeros(r.size, bool)),
        ]
        cat = [np.concatenate([p[i] for p in parts]) for i in range(6)]
        nonempty = cat[2] > cat[1]
        rec, la, lb, xa, xb, final = (c[nonempty] for c in cat)
    order = np.lexsort((la, rec))
    return rec[order], la[order], lb[order], xa[order], xb[order], conv


STEP_CAP = 1e-3  # m, rad: the largest float Newton step (a node is < 1 mm from the last)


BLOCK = 512  # records proven at once: bounds the memory (about 1 GB for 4096 at once)


def prove_jumps(
    cons: Consts, path, x_before: np.ndarray, taut_before: np.ndarray, opts=None, info=None
):
    """Prove the continuation along `path` (a `JumpPathV`) from the equilibrium near the
    float poses x_before (n, 6) (chart of cons), configuration taut_before, to lam = 1.
    info: a dict, filled with the pieces (rec, la, lb, res, mu, radius, piece_ok) of the
    first try, for diagnostics. The records that try leaves are tried again with
    opts["retry"]. Records are proven BLOCK at a time."""
    opts = {**DEFAULT_MONO, **(opts or {})}
    n, m = taut_before.shape
    if n == 0:
        empty = np.zeros((0, 6))
        return MonoResult(np.zeros(0, bool), np.zeros(0, object), Iv(empty, empty), empty,
                          np.zeros((0, m), bool), np.zeros(0, int))  # fmt: skip
    parts, infos = [], []
    for a in range(0, n, BLOCK):
        rows = np.arange(a, min(a + BLOCK, n))
        part_info: dict | None = {} if info is not None else None
        parts.append(
            _prove_block(
                cons.take(rows), path.take(rows), x_before[rows], taut_before[rows], opts, part_info
            )  # fmt: skip
        )
        if part_info is not None:
            part_info["rec"] = part_info["rec"] + a
            infos.append(part_info)
    if info is not None and infos:
        info.update({k: np.concatenate([d[k] for d in infos]) for k in infos[0]})
    return MonoResult(
        np.concatenate([p.ok for p in parts]),
        np.concatenate([p.why for p in parts]),
        Iv(np.concatenate([p.end.lo for p in parts]), np.concatenate([p.end.hi for p in parts])),
        np.concatenate([p.x_end for p in parts]),
        np.concatenate([p.taut_end for p in parts]),
        np.concatenate([p.pieces for p in parts]),
    )


def _prove_block(cons, path, x_before, taut_before, opts, info):
    with np.errstate(all="ignore"):  # inf / NaN are data here: they fail every test
        res = _prove_jumps(cons, path, x_before, taut_before, opts, info)
        again = np.flatnonzero(~res.ok)
        if opts["retry"] is None or again.size == 0:
            return res
        finer = {**opts, **opts["retry"], "retry": None}
        res2 = _prove_jumps(cons.take(again), path.take(again), x_before[again],
                            taut_before[again], finer, None)  # fmt: skip
    for f in ("ok", "why", "x_end", "taut_end", "pieces"):
        getattr(res, f)[again] = getattr(res2, f)
    res.end.lo[again], res.end.hi[again] = res2.end.lo, res2.end.hi
    return res


def every_piece(rec: np.ndarray, piece_ok: np.ndarray, n: int) -> np.ndarray:
    """(n,) True for the records that have pieces (rows rec) and all of them passed."""
    failed = np.bincount(rec, weights=(~piece_ok).astype(float), minlength=n)
    return (np.bincount(rec, minlength=n) > 0) & (failed == 0)


def _prove_jumps(cons, path, x_before, taut_before, opts, info):
    n, m = taut_before.shape
    why = np.full(n, "", dtype=object)
    rec, la, lb, xa, xb, conv = _pieces(cons, path, x_before, opts)
    why[~conv] = "float equilibrium along the jump not found"
    nrow = rec.size
    xa = np.where(np.isfinite(xa), xa, 0.0)
    xb = np.where(np.isfinite(xb), xb, 0.0)
    # the piece: lam in [lam_m - half, lam_m + half] (exact reals, holding [la, lb])
    lam_m = 0.5 * la + 0.5 * lb
    half = up_nonneg(np.maximum(up(lam_m - la), up(lb - lam_m)))
    cm = 0.5 * xa + 0.5 * xb
    with np.errstate(all="ignore"):
        v = (xb - xa) / (lb - la)[:, None]  # c'(lam): the centre c(lam) = cm + (lam - lam_m) v
    v = np.where(np.isfinite(v), v, 0.0)
    cons_p = cons.take(rec)
    p_rows = path.take(rec)
    l0m = p_rows.at(lam_m)
    l0_piece = p_rows.over(dn(lam_m - half), up(lam_m + half))
    l0dot = p_rows.velocity_over(la, lb)
    span = Iv(-half, half)[:, None]
    chord = Iv(cm) + span * v
    # the preconditioner: H at the middle with the cables taut at both float ends
    qa = terms(cons_p, xa, p_rows.float(la))
    qb = terms(cons_p, xb, p_rows.float(lb))
    sure0 = (qa.s > 0) & (qb.s > 0)
    qm = terms(cons_p, cm, p_rows.float(lam_m))
    pm, bad = _precond(hessian(qm, np.where(sure0, cons_p.k, 0.0)))
    # residual bound along the chord: |P G(c(lam), l0(lam))| for every lam of the piece
    qm_iv = terms(cons_p, Iv(cm), l0m)
    gm = gradient(qm_iv)
    qc = along_chord(terms(cons_p, chord, l0_piece), qm_iv.s, cons_p.k, v, l0dot, half)
    dg = chord_derivative(qc, cons_p.k, v, l0dot)
    res = _norm_upper(point_times(pm, (gm + span * dg)[..., None])[..., 0])
    cn = _column_norms(pm)
    r = res * float(opts["radius_factor"])
    need = up_nonneg(res * (1.0 + 2.0**-20))  # mu r must exceed this (a margin: r_e < r)
    mu = np.full(nrow, -np.inf)
    r_ok = np.full(nrow, np.nan)
    todo = ~bad & np.isfinite(res)
    for _attempt in range(2):
        idx = np.flatnonzero(todo)
        if idx.size == 0:
            break
        c_i = cons_p.take(idx)
        ur = up_nonneg(r[idx, None] * cn[idx])
        qu = terms(c_i, _box(chord[idx], ur), l0_piece[idx])
        s_mid = terms(c_i, _box(cm[idx], ur), l0m[idx]).s
        qu = along_chord(qu, s_mid, c_i.k, v[idx], l0dot[idx], half[idx])
        a_mat = hessian(qu, elastic(qu, c_i.k, lower=True))
        pa = point_times(pm[idx], a_mat)
        mu_u = _min_eigen(point_times(pm[idx], pa.swapaxes(1, 2)).swapaxes(1, 2))
        good = (mu_u > 0) & (dn(mu_u * r[idx]) > need[idx])
        mu[idx[good]] = mu_u[good]
        r_ok[idx[good]] = r[idx[good]]
        # a second try with the radius this mu asks for (a larger box: mu can only drop)
        retry = ~good & (mu_u > 0)
        with np.errstate(all="ignore"):
            r[idx[retry]] = up_nonneg(1.25 * need[idx[retry]] / mu_u[retry])
        todo[:] = False
        todo[idx[retry]] = True
    piece_ok = mu > 0
    ok_rec = conv & every_piece(rec, piece_ok, n)
    why[conv & ~ok_rec] = "monotonicity not proven on a piece"
    ur_ok = up_nonneg(np.where(np.isfinite(r_ok), r_ok, 0.0)[:, None] * cn)
    first = np.r_[True, rec[1:] != rec[:-1]]
    last = np.r_[rec[1:] != rec[:-1], True]

    def u_at(rows, lam):
        """The boxes U(lam) of the rows at the float lam (rows)."""
        off = (Iv(lam) - lam_m[rows])[:, None] * v[rows]
        return _box(Iv(cm[rows]) + off, ur_ok[rows])

    def tight(rows, xn, lam):
        """Boxes |y| <= |P G(x_node)| / mu around float nodes xn with the rows' P and mu."""
        gn = gradient(terms(cons_p.take(rows), Iv(xn), p_rows.take(rows).at(lam)))
        rn = _norm_upper(point_times(pm[rows], gn[..., None])[..., 0])
        with np.errstate(all="ignore"):
            rad = up_nonneg(up_nonneg(rn / np.maximum(mu[rows], 1e-300)) * (1.0 + 2.0**-20))
        return _box(xn, up_nonneg(rad[:, None] * cn[rows]))

    # start: the equilibrium before the jump, near the float pose before it
    f_rows = np.flatnonzero(first)
    start = tight(f_rows, xa[f_rows], la[f_rows])
    u0 = u_at(f_rows, la[f_rows])
    good = _inside(start, u0) & _inside(Iv(x_before[rec[f_rows]]), u0) & (la[f_rows] == 0.0)
    ok_rec[rec[f_rows][~good]] = False
    # chaining: the box at a shared node, from the earlier piece, inside both U's
    j_rows = np.flatnonzero(~last)
    e = tight(j_rows, xb[j_rows], lb[j_rows])
    good = _inside(e, u_at(j_rows, lb[j_rows])) & _inside(e, u_at(j_rows + 1, lb[j_rows]))
    good &= la[j_rows + 1] == lb[j_rows]
    ok_rec[rec[j_rows][~good]] = False
    # end: lam = 1
    l_rows = np.flatnonzero(last)
    end = tight(l_rows, xb[l_rows], lb[l_rows])
    good = _inside(end, u_at(l_rows, lb[l_rows])) & (lb[l_rows] == 1.0)
    ok_rec[rec[l_rows][~good]] = False
    why[conv & ~ok_rec & (why == "")] = "monotonicity not proven on a piece"
    # configurations at both ends, from the signs of the stretches over the tight boxes
    s0 = terms(cons, start, path.at(np.zeros(n))).s
    s1 = terms(cons, end, path.at(np.ones(n))).s
    known0 = (s0.lo > 0) | (s0.hi < 0)
    known1 = (s1.lo > 0) | (s1.hi < 0)
    same0 = np.all(known0 & ((s0.lo > 0) == taut_before), axis=1)
    bad0 = ok_rec & ~same0
    why[bad0] = "configuration before the jump not proven"
    ok_rec &= same0
    bad1 = ok_rec & ~np.all(known1, axis=1)
    why[bad1] = "configuration after the jump not proven"
    ok_rec &= ~bad1
    why[ok_rec] = ""
    x_end = xb[l_rows]
    if info is not None:
        info.update(rec=rec, la=la, lb=lb, res=res, mu=mu, radius=r_ok, piece_ok=piece_ok)
    return MonoResult(ok_rec, why, end, x_end, s1.lo > 0, np.bincount(rec, minlength=n))


def end_state(cons: Consts, end: Iv, x_end: np.ndarray, taut: np.ndarray):
    """The pose box at lam = 1 as a box (n, 6 + m) of `_fastsys`'s unknowns z = (p, g, rho)
    (rho_k = |A_k - B_k| over the box for a taut cable, the dummy 0 for a slack one), and
    the float z there: what the period after the jump starts from."""
    rho = _sqrt(sqnorm3(cable_parts(cons, end, cons.b0_iv)[-1]))
    rho_f = _sqrt(sqnorm3(cable_parts(cons, x_end, cons.b0_f)[-1]))
    lo = np.concatenate([end.lo, np.where(taut, rho.lo, 0.0)], axis=1)
    hi = np.concatenate([end.hi, np.where(taut, rho.hi, 0.0)], axis=1)
    return Iv(lo, hi), np.concatenate([x_end, np.where(taut, rho_f, 0.0)], axis=1)
