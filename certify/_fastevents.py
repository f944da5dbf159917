"""Zeros of the event functions on proven pieces, for a batch (the fast pass's `_events`).

On a piece proven by Krawczyk (`_fastpieces`), the branch z(s) is smooth and
phi_k(s) = psi_k(z(s), l0(s)) = |A_k B_k|^2 - l0_k^2 for every cable k. For every piece and
cable, the search proves, on slices S of the piece (halved where undecided):

- exclusion: 0 is not in psi_k(E(S), L(S)), E(S) the contracted box of the branch over S,
  nor in the mean-value form phi_k(m) + phi_k'(S) (S - m), m the middle of S;
- or monotonicity and the signs at the ends: phi_k'(S) excludes 0 and the signs of phi_k
  at both ends of S are proven. The same sign: no zero in S; opposite signs: exactly one
  simple zero in S (a crossing, rising when phi_k' > 0).

phi_k' = grad_z psi_k . v + d psi_k / ds with v = dz/ds the solution of J v = -dF/dl0 . V:
for every J in the piece's J(Y, L) and R its preconditioner, any solution satisfies
v = R b + (I - R J) v, so with q < 1 (q bounds C = I - R J(Y, L) in the max norm scaled by
the radii of Y) every solution has |v| <= |R b| / (1 - q) in that norm, and v lies in
(R b + C V) & V for any box V holding it.

A crossing's enclosure is narrowed by the interval Newton operator N(S) = m - phi_k(m) / D,
D an enclosure of phi_k' over S (every zero in S lies in N(S)).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._fastiv import Iv, dn, matmul_upper, mr_times, point_times, up, up_nonneg
from ._fastpieces import Pieces, contract, point_box, quadratic
from ._fastsys import psi, slope_terms


def _linear_enclosure(pc: Pieces, b: Iv, rounds: int = 2) -> Iv:
    """A box holding every solution of J v = b, J in the pieces' J(Y, L) (rows of pc).

    In the norm |v|_w = max_i |v_i| / w_i (w = the radii of Y): every solution satisfies
    v = R b + C v, so |v|_w <= |R b|_w / (1 - q), q >= max_i (|C| w)_i / w_i, when q < 1."""
    rb = point_times(pc.r, b[..., None])[..., 0]
    w = np.maximum(pc.y, 2.0**-1000)
    cw = matmul_upper(up_nonneg(np.abs(pc.cm) + pc.cr), w[..., None])[..., 0]
    q = np.max(up_nonneg(cw / w), axis=1)
    ok = q < 1.0
    with np.errstate(all="ignore"):
        scale = up_nonneg(np.max(up_nonneg(rb.mag() / w), axis=1) / dn(1.0 - q))
    vmax = up_nonneg(scale[:, None] * w)
    vmax = np.where(ok[:, None], vmax, np.inf)
    v = Iv(-vmax, vmax)
    for _ in range(rounds):
        step = rb + mr_times(pc.cm, pc.cr, v[..., None])[..., 0]
        v = step.intersect(v)
    return Iv(np.where(ok[:, None], v.lo, -np.inf), np.where(ok[:, None], v.hi, np.inf))


def slope(cons, path_rows, taut, pc: Pieces, box: Iv, lo, hi) -> Iv:
    """Enclosure (rows, m) of phi_k' for s in [lo, hi] with the branch in box (rows of pc;
    path_rows: the path of these rows)."""
    L = path_rows.over(lo, hi)
    vel = path_rows.velocity_over(lo, hi)
    b, gp, gg, direct = slope_terms(cons, box, L, vel, taut)
    v = _linear_enclosure(pc, b)
    vp, vg = v[:, None, 0:3], v[:, None, 3:6]
    dot = gp[..., 0] * vp[..., 0] + gp[..., 1] * vp[..., 1] + gp[..., 2] * vp[..., 2]
    dot = dot + gg[..., 0] * vg[..., 0] + gg[..., 1] * vg[..., 1] + gg[..., 2] * vg[..., 2]
    return dot + direct


def psi_at(cons, path_rows, taut, pc: Pieces, s) -> Iv:
    """phi_k (rows, m) at the float parameters s (rows,) by a tight box of the branch."""
    l0 = path_rows.at(s)
    box = point_box(cons, l0, taut, quadratic(pc, s), pc, rounds=0, first=4)
    out = psi(cons, box, l0)
    empty = np.any(box.lo > box.hi, axis=1)
    return Iv(np.where(empty[:, None], -np.inf, out.lo), np.where(empty[:, None], np.inf, out.hi))


@dataclasses.dataclass
class Crossings:
    """Proven simple zeros: piece row, cable, parameter enclosure [lo, hi], rising."""

    piece: np.ndarray
    cable: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    rising: np.ndarray


def search(cons, path, taut, pc: Pieces, slices: int, max_depth: int, closed=None, start=None):
    """Every zero of every cable's phi_k on every piece.

    path, taut: of the followed rows (pc.rec indexes them). closed: optional (pieces, m)
    bool, cables not searched on a piece (their sign is proven otherwise). start: optional
    (pieces,) parameters from which each piece is searched (default its start).
    Returns (fail (pieces,), Crossings): fail where a slice stayed undecided at the last
    depth, the box emptied, or a taut cable's rho was not proven positive."""
    n_p, m = pc.rec.shape[0], taut.shape[1]
    fail = np.zeros(n_p, dtype=bool)
    found = []
    pid = np.arange(n_p)
    lo = pc.a.copy() if start is None else np.asarray(start, dtype=float).copy()
    hi = pc.b.copy()
    open_ = np.ones((n_p, m), dtype=bool) if closed is None else ~closed
    frac = np.arange(slices + 1) / slices
    # phi_k at (followed row, parameter), computed once: the end of a slice is the start of
    # the next one and the middle of its parent, and the end of a piece the start of the
    # next piece of the row. Either piece's enclosure of the branch's zero there is valid
    # (consecutive pieces are chained: that zero is the unique one in both Y).
    cache: dict[tuple[int, float], tuple[np.ndarray, np.ndarray]] = {}
    # ... and at the ends of a piece it comes from the cover's boxes there (`Pieces.box_a`,
    # `box_b`: enclosures of the same zero), where they were made
    ends: dict[tuple[int, float], tuple[bool, int]] = {}  # made at the first use

    def end_boxes():
        for at_b, s_end, box in ((True, pc.b, pc.box_b), (False, pc.a, pc.box_a)):
            have = np.flatnonzero(np.all(np.isfinite(box.lo) & (box.lo <= box.hi), axis=1))
            keys = zip(pc.rec[have].tolist(), s_end[have].tolist(), strict=True)
            for i, key in zip(have.tolist(), keys, strict=True):
                ends.setdefault(key, (at_b, i))

    def psi_cached(c_s, p_s, t_s, sp, local, s_vals):
        keys = list(zip(pc.rec[pid[local]].tolist(), s_vals.tolist(), strict=True))
        todo: dict[tuple[int, float], int] = {}
        for i, key in enumerate(keys):
            if key not in cache and key not in todo:
                todo[key] = i
        if todo and not ends:
            end_boxes()
        boxed = [key for key in todo if key in ends]
        if boxed:
            pieces_b = np.array([ends[k][1] for k in boxed])
            from_b = np.array([ends[k][0] for k in boxed])
            lo_b = np.where(from_b[:, None], pc.box_b.lo[pieces_b], pc.box_a.lo[pieces_b])
            hi_b = np.where(from_b[:, None], pc.box_b.hi[pieces_b], pc.box_a.hi[pieces_b])
            rows_b = pc.rec[pieces_b]
            s_b = np.array([k[1] for k in boxed])
            val = psi(cons.take(rows_b), Iv(lo_b, hi_b), path.take(rows_b).at(s_b))
            for j, key in enumerate(boxed):
                cache[key] = (val.lo[j], val.hi[j])
                del todo[key]
        if todo:
            first = np.fromiter(todo.values(), dtype=int, count=len(todo))
            rows = local[first]
            val = psi_at(c_s.take(rows), p_s.take(rows), t_s[rows], sp.take(rows), s_vals[first])
            for j, key in enumerate(todo):
                cache[key] = (val.lo[j], val.hi[j])
        lo_ = np.array([cache[k][0] for k in keys]).reshape(len(keys), m)
        hi_ = np.array([cache[k][1] for k in keys]).reshape(len(keys), m)
        return Iv(lo_, hi_)

    for depth in range(max_depth + 2):
        keep = np.any(open_, axis=1) & ~fail[pid]
        pid, lo, hi, open_ = pid[keep], lo[keep], hi[keep], open_[keep]
        if pid.size == 0:
            break
        sp = pc.take(pid)
        rows = sp.rec
        c_s, p_s, t_s = cons.take(rows), path.take(rows), taut[rows]
        L = p_s.over(lo, hi)
        whole = (lo == sp.a) & (hi == sp.b)
        if np.all(whole):
            e = sp.enc  # the piece's Krawczyk enclosure: the branch over the whole piece
        else:
            e = contract(c_s, L, t_s, quadratic(sp, 0.5 * lo + 0.5 * hi), sp.outer(), sp, 3)
        empty = np.any(e.lo > e.hi, axis=1)
        rho_bad = np.any(t_s & ~(e.lo[:, 6:] > 0), axis=1)
        fail[pid[empty | rho_bad]] = True
        ps = psi(c_s, e, L)
        open_ &= ~((ps.lo > 0) | (ps.hi < 0))
        busy = np.any(open_, axis=1) & ~empty & ~rho_bad
        if np.any(busy):
            ib = np.flatnonzero(busy)
            sb = sp.take(ib)
            d = slope(c_s.take(ib), p_s.take(ib), t_s[ib], sb, e[ib], lo[ib], hi[ib])
            mono = ((d.lo > 0) | (d.hi < 0)) & open_[ib]
            im = np.flatnonzero(np.any(mono, axis=1))
            if im.size:
                rows_m = ib[im]
                a_ = psi_cached(c_s, p_s, t_s, sp, rows_m, lo[rows_m])
                b_ = psi_cached(c_s, p_s, t_s, sp, rows_m, hi[rows_m])
                pos_a, neg_a = a_.lo > 0, a_.hi < 0
                pos_b, neg_b = b_.lo > 0, b_.hi < 0
                mono_m = mono[im]
                same = mono_m & ((pos_a & pos_b) | (neg_a & neg_b))
                cross = mono_m & ((pos_a & neg_b) | (neg_a & pos_b))
                for r_, k_ in zip(*np.nonzero(cross), strict=True):
                    row = rows_m[r_]
                    found.append((pid[row], k_, lo[row], hi[row], bool(d.lo[im[r_], k_] > 0)))
                sub = open_[rows_m]
                sub &= ~(same | cross)
                open_[rows_m] = sub
            # the mean-value form: phi_k(S) in phi_k(mid) + phi_k'(S) (S - mid)
            iv = np.flatnonzero(np.any(open_[ib], axis=1))
            if iv.size:
                rows_v = ib[iv]
                mid = 0.5 * lo[rows_v] + 0.5 * hi[rows_v]
                pm = psi_cached(c_s, p_s, t_s, sp, rows_v, mid)
                ds = Iv(dn(lo[rows_v] - mid), up(hi[rows_v] - mid))[:, None]
                mv = pm + d[iv] * ds
                open_[rows_v] &= ~((mv.lo > 0) | (mv.hi < 0))
        still = np.any(open_, axis=1)
        if depth == max_depth + 1:
            fail[pid[still]] = True
            break
        sel = np.flatnonzero(still)
        if sel.size == 0:
            break
        if depth == 0 and slices > 1:
            k = slices
            a_, w_ = np.repeat(lo[sel], k), np.repeat(hi[sel] - lo[sel], k)
            last = np.tile(np.arange(k) == k - 1, sel.size)
            new_lo = a_ + w_ * np.tile(frac[:-1], sel.size)
            hi = np.where(last, np.repeat(hi[sel], k), a_ + w_ * np.tile(frac[1:], sel.size))
            lo, pid, open_ = new_lo, np.repeat(pid[sel], k), np.repeat(open_[sel], k, axis=0)
        else:
            mid = 0.5 * lo[sel] + 0.5 * hi[sel]
            lo, hi = np.stack([lo[sel], mid], 1).ravel(), np.stack([mid, hi[sel]], 1).ravel()
            pid, open_ = np.repeat(pid[sel], 2), np.repeat(open_[sel], 2, axis=0)
    if found:
        arr = list(zip(*found, strict=True))
        cr = Crossings(
            np.array(arr[0], dtype=int),
            np.array(arr[1], dtype=int),
            np.array(arr[2], dtype=float),
            np.array(arr[3], dtype=float),
            np.array(arr[4], dtype=bool),
        )
    else:
        e = np.zeros(0)
        cr = Crossings(e.astype(int), e.astype(int), e, e, e.astype(bool))
    return fail, cr


def float_root(cons, path_rows, pc: Pieces, cable, lo, hi, iters: int = 8) -> np.ndarray:
    """A float guess of the zero of phi_k (k = cable[i]) on [lo[i], hi[i]] of piece row i:
    the Illinois variant of regula falsi on psi_k along the pieces' quadratic interpolation
    of the branch (`quadratic`). Only an expansion point for `narrow` (any point of the
    slice is valid there); NaN-free: the slice's middle where the ends do not bracket."""
    ar = np.arange(lo.size)

    def g(t):
        return psi(cons, quadratic(pc, t), path_rows.float(t))[ar, cable]

    a, b = lo.copy(), hi.copy()
    fa, fb = g(a), g(b)
    ok = np.isfinite(fa) & np.isfinite(fb) & (np.sign(fa) * np.sign(fb) < 0)
    side = np.zeros(lo.size)
    for _ in range(iters):
        with np.errstate(all="ignore"):
            c = np.clip((a * fb - b * fa) / (fb - fa), a, b)
        c = np.where(ok & np.isfinite(c), c, 0.5 * a + 0.5 * b)
        fc = g(c)
        left = np.sign(fc) == np.sign(fa)  # the zero lies in [c, b]
        a, fa, b, fb = (
            np.where(left, c, a), np.where(left, fc, fa), np.where(left, b, c),
            np.where(left, fb, fc),
        )  # fmt: skip
        # Illinois: halve the value kept twice in a row at the same end
        fb = np.where(left & (side > 0), 0.5 * fb, fb)
        fa = np.where(~left & (side < 0), 0.5 * fa, fa)
        side = np.where(left, 1.0, -1.0)
    with np.errstate(all="ignore"):
        c = (a * fb - b * fa) / (fb - fa)
    inside = ok & np.isfinite(c) & (c >= lo) & (c <= hi)
    return np.where(inside, c, 0.5 * lo + 0.5 * hi)


def narrow(cons, path_rows, taut, pc: Pieces, cable, lo, hi, iters: int = 8, guess=None):
    """Interval Newton on crossings (row i: cable[i] on [lo[i], hi[i]] of piece row i of pc):
    the narrowed enclosures, still holding the zero. guess: optional float points (rows,)
    inside the slices, the first expansion point (`float_root`: near the zero, one step
    then narrows about as far as interval Newton goes); else the slices' middles."""
    lo, hi = lo.copy(), hi.copy()
    rows = np.arange(lo.size)
    for it in range(iters):
        if rows.size == 0:
            break
        c_r, p_r, t_r, s_r = cons.take(rows), path_rows.take(rows), taut[rows], pc.take(rows)
        a, b = lo[rows], hi[rows]
        mid = 0.5 * a + 0.5 * b
        if it == 0 and guess is not None:
            mid = np.clip(guess, a, b)
        e = contract(c_r, p_r.over(a, b), t_r, quadratic(s_r, mid), s_r.outer(), s_r, 3)
        ar, k = np.arange(rows.size), cable[rows]
        d = slope(c_r, p_r, t_r, s_r, e, a, b)[ar, k]
        mono = (d.lo > 0) | (d.hi < 0)
        ph = psi_at(c_r, p_r, t_r, s_r, mid)[ar, k]
        with np.errstate(all="ignore"):
            nn = Iv(mid) - ph / d
        new_lo = np.where(mono, np.maximum(a, nn.lo), a)
        new_hi = np.where(mono, np.minimum(b, nn.hi), b)
        ok = mono & (new_lo <= new_hi)
        lo[rows] = np.where(ok, new_lo, a)
        hi[rows] = np.where(ok, new_hi, b)
        # on while it converges (interval Newton: quadratically, then it stalls); after a
        # step from a float zero, only where it narrowed little (the guess was poor): from
        # there a step gains next to nothing (the width is set by that of phi_k(m) / D)
        width = new_hi - new_lo
        on = ok & (width < 0.25 * (b - a))
        if it == 0 and guess is not None:
            on &= width >= 1e-3 * (b - a)
        rows = rows[on]
    return lo, hi
