"""Krawczyk pieces of a path for a batch of records, and the contraction inside them.

A piece [a, b] of a path (`_fastpaths`) for a configuration: float points at a, the middle
and b, a preconditioner R, and the parametric Krawczyk test of `_krawczyk` with
epsilon-inflation of Y = x~ + [-y, y], in float64 intervals (`_fastiv`): success when
K(Y) - x~ = -R F(x~, L) + (I - R J(Y, L)) [-y, y] lies in (-y, y), L the enclosure of l0 over
the piece. Then, for every l0 in L, F(., l0) has exactly one zero in Y (Krawczyk 1969), and
every J in J(Y, L) is regular: the zero is a smooth function of the path parameter.

Inside a proven piece, the contraction E <- (x~ - R F(x~, L') + C (E - x~)) & E with the
piece's C = I - R J(Y, L) keeps every zero in E for rest lengths in L' (a part of L): the
mean-value argument needs the segment from x~ to the zero inside the box where J is
enclosed, so x~ is moved into Y first.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._fastiv import Iv, dn, eye_minus_point_times, mr_times, point_times, up
from ._fastsys import jacobian, newton, residual, residual_jacobian


@dataclasses.dataclass
class Pieces:
    """Krawczyk pieces, flat over (record, piece); rec: index into the followed subset."""

    rec: np.ndarray
    a: np.ndarray
    b: np.ndarray
    za: np.ndarray
    zm: np.ndarray
    zb: np.ndarray
    y: np.ndarray
    r: np.ndarray
    cm: np.ndarray  # I - R J(Y, L) over the piece, in [cm - cr, cm + cr]
    cr: np.ndarray
    enc: Iv  # K(Y): the branch over the whole piece
    # enclosures of the branch's zero at a and at b for the point rest lengths there (the
    # cover's start box and chaining box; NaN where not made): the event search's values of
    # the event functions at the ends of a piece come from them
    box_a: Iv
    box_b: Iv

    def take(self, idx) -> Pieces:
        return Pieces(*(getattr(self, f.name)[idx] for f in dataclasses.fields(self)))

    @staticmethod
    def join(parts: list[Pieces]) -> Pieces:
        def cat(name):
            vals = [getattr(p, name) for p in parts]
            if isinstance(vals[0], Iv):
                return Iv(
                    np.concatenate([v.lo for v in vals]), np.concatenate([v.hi for v in vals])
                )
            return np.concatenate(vals)

        return Pieces(*(cat(f.name) for f in dataclasses.fields(Pieces)))

    def outer(self) -> Iv:
        """An enclosure of the real box Y = zm + [-y, y]."""
        return Iv(dn(self.zm - self.y), up(self.zm + self.y))

    def inner(self) -> tuple[np.ndarray, np.ndarray]:
        """Float bounds inside the real box Y (a float point between them lies in Y)."""
        return up(self.zm - self.y), dn(self.zm + self.y)


def inverse(jac: np.ndarray) -> np.ndarray:
    with np.errstate(all="ignore"):
        try:
            return np.linalg.inv(jac)
        except np.linalg.LinAlgError:
            out = np.full_like(jac, np.nan)
            for i in range(jac.shape[0]):
                try:
                    out[i] = np.linalg.inv(jac[i])
                except np.linalg.LinAlgError:
                    pass
            return out


def _solve(jac, f):
    with np.errstate(all="ignore"):
        try:
            return np.linalg.solve(jac, f[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return np.full_like(f, np.nan)


def _three_points(cons, path, taut, z_guess, a, sm, b):
    """Float points at a, sm, b and a preconditioner R.

    za: one Newton step from the guess (a start pose: already near the zero); zm: two chord
    steps from za with R = J(guess)^-1 (a centre need not be a zero); zb: chord steps on to
    the end (the end box is tight only around an accurate zero; rows whose last step is
    still large get plain Newton). R is also the preconditioner (any R is valid)."""
    l0a, l0m, l0b = path.float(a), path.float(sm), path.float(b)
    f, jg = residual_jacobian(cons, z_guess, l0a, taut)
    r = inverse(jg)
    za = z_guess - np.einsum("nij,nj->ni", r, f)
    zm = za
    for _ in range(2):
        zm = zm - np.einsum("nij,nj->ni", r, residual(cons, zm, l0m, taut))
    zb = zm
    for _ in range(4):  # chord steps: the rate is |I - R J| ~ the motion over the piece
        step = np.einsum("nij,nj->ni", r, residual(cons, zb, l0b, taut))
        zb = zb - step
    scale = np.maximum(1.0, np.max(np.abs(zb), axis=1))
    big = ~(np.max(np.abs(step), axis=1) <= 1e-13 * scale)
    if np.any(big):
        idx = np.flatnonzero(big)
        zb[idx], _ = newton(cons.take(idx), l0b[idx], zb[idx], taut[idx])
    ok = np.all(np.isfinite(za) & np.isfinite(zm) & np.isfinite(zb), axis=1)
    return za, zm, zb, r, ok


def krawczyk_pieces(cons, path, taut, z_guess, a, b, need, max_iter: int = 6):
    """One Krawczyk piece [a, b] per row; need: a box (or None) that must lie in Y.

    Returns (ok (n,), Pieces for every row; rows with ok False hold garbage)."""
    n_rec = a.shape[0]
    sm = 0.5 * a + 0.5 * b
    za, zm, zb, r, ok = _three_points(cons, path, taut, z_guess, a, sm, b)
    ok &= np.all(np.isfinite(r), axis=(1, 2))
    L = path.over(a, b)
    rf = point_times(r, residual(cons, Iv(zm), L, taut)[..., None])[..., 0]
    spread = np.maximum(np.abs(zb - zm), np.abs(za - zm))
    if need is not None:
        spread = np.maximum(spread, np.maximum(need.hi - zm, zm - need.lo))
    mag = rf.mag() + 1.5 * spread
    n = zm.shape[1]
    y_out = np.full((n_rec, n), np.nan)
    c_m = np.full((n_rec, n, n), np.nan)
    c_r = np.full((n_rec, n, n), np.nan)
    e_lo = np.full((n_rec, n), np.nan)
    e_hi = np.full((n_rec, n), np.nan)
    done = np.zeros(n_rec, dtype=bool)
    active = np.flatnonzero(ok & np.all(np.isfinite(mag), axis=1))
    for _ in range(max_iter):
        if active.size == 0:
            break
        y = 1.1 * mag[active] + 1e-300
        zma = zm[active]
        box = Iv(dn(zma - y), up(zma + y))
        cons_a = cons.take(active)
        jac = jacobian(cons_a, box, L[active], taut[active])
        cm, cr = eye_minus_point_times(r[active], jac)
        k = -rf[active] + mr_times(cm, cr, Iv(-y, y)[..., None])[..., 0]
        good = np.all(k.lo > -y, axis=1) & np.all(k.hi < y, axis=1)
        if need is not None:
            nd = need[active]
            good &= np.all(nd.lo >= up(zma - y), axis=1) & np.all(nd.hi <= dn(zma + y), axis=1)
        win = active[good]
        done[win] = True
        y_out[win] = y[good]
        c_m[win], c_r[win] = cm[good], cr[good]
        enc = k[good] + zma[good]
        e_lo[win], e_hi[win] = enc.lo, enc.hi
        keep = ~good & np.all(np.isfinite(k.lo) & np.isfinite(k.hi), axis=1)
        mag[active[keep]] = k.mag()[keep]
        active = active[keep]
    none = np.full((n_rec, n), np.nan)
    pieces = Pieces(
        np.arange(n_rec), a, b, za, zm, zb, y_out, r, c_m, c_r, Iv(e_lo, e_hi),
        Iv(none, none), Iv(none, none),
    )  # fmt: skip
    return done, pieces


def contract(cons, l0: Iv, taut, center, box: Iv, pc: Pieces, rounds: int, c=None, more=0):
    """Krawczyk contraction rounds E <- K(E) & E inside the pieces' boxes Y: every zero in
    box for the rest lengths l0 stays inside. The centre is moved into Y (the mean-value
    argument needs the segment from it to the zero inside the box where J is enclosed).
    c: (cm, cr) of another valid I - R J (default: the pieces'). more: up to that many
    further rounds on the rows still wider than 1e-12 (relative), while a round at least
    halves the widest component."""
    lo, hi = pc.inner()
    center = np.minimum(np.maximum(center, lo), hi)
    cm, cr = (pc.cm, pc.cr) if c is None else c
    rf = point_times(pc.r, residual(cons, Iv(center), l0, taut)[..., None])[..., 0]
    e = box
    for _ in range(rounds):
        k = (mr_times(cm, cr, (e - center)[..., None])[..., 0] - rf) + center
        e = k.intersect(e)
    if more > 0:
        # more rounds where the box is still wide and each round at least halves it
        e = Iv(e.lo.copy(), e.hi.copy())
        rows = np.flatnonzero(_wide(e, center) & np.all(e.lo <= e.hi, axis=1))
        for _ in range(more):
            if rows.size == 0:
                break
            sub, cen = e[rows], center[rows]
            k = (mr_times(cm[rows], cr[rows], (sub - cen)[..., None])[..., 0] - rf[rows]) + cen
            nxt = k.intersect(sub)
            e.lo[rows], e.hi[rows] = nxt.lo, nxt.hi
            shrunk = np.max(nxt.width(), axis=1) <= 0.5 * np.max(sub.width(), axis=1)
            rows = rows[_wide(nxt, cen) & shrunk & np.all(nxt.lo <= nxt.hi, axis=1)]
    return e


def _wide(e: Iv, center) -> np.ndarray:
    """Rows of a box still wider than 1e-12 (relative to the centre, at least absolute)."""
    return np.any(e.width() > 1e-12 * np.maximum(1.0, np.abs(center)), axis=1)


def point_box(
    cons, l0: Iv, taut, center, pieces: Pieces, rounds: int = 8, first: int = 3, more: int = 0
):
    """Tight enclosure of the piece's zero for the point rest lengths l0 (rows of pieces).

    `first` rounds with the piece's C; then, where the box is still wide, up to `more`
    rounds with the same C while each at least halves the widest component (cheap: no new
    Jacobian and no new residual; with a point l0 a round shrinks the box by about the
    piece's contraction factor); where it is still wide, C is formed again on the small box
    for `rounds` more (rounds=0: no second stage)."""
    e = contract(cons, l0, taut, center, pieces.outer(), pieces, first, more=more)
    slow = _wide(e, center)
    slow &= rounds > 0
    slow &= np.all(e.lo <= e.hi, axis=1)
    if np.any(slow):
        # C formed again on the contracted box (it lies in Y, so J over it is valid there)
        idx = np.flatnonzero(slow)
        sub, pc = e[idx], pieces.take(idx)
        lo, hi = pc.inner()
        cen = np.minimum(np.maximum(center[idx], lo), hi)
        region = sub.hull(Iv(cen))  # holds the segment from the centre to the zero
        c2 = eye_minus_point_times(pc.r, jacobian(cons.take(idx), region, l0[idx], taut[idx]))
        e2 = contract(cons.take(idx), l0[idx], taut[idx], cen, sub, pc, rounds, c2)
        e = Iv(e.lo.copy(), e.hi.copy())
        e.lo[idx], e.hi[idx] = e2.lo, e2.hi
    return e


def quadratic(pc: Pieces, t: np.ndarray) -> np.ndarray:
    """Interpolation of (a, za), (mid, zm), (b, zb) at t (a float point for each row)."""
    a, b = pc.a, pc.b
    m = 0.5 * a + 0.5 * b
    with np.errstate(invalid="ignore", divide="ignore"):
        la = (t - m) * (t - b) / ((a - m) * (a - b))
        lm = (t - a) * (t - b) / ((m - a) * (m - b))
        lb = (t - a) * (t - m) / ((b - a) * (b - m))
    return la[:, None] * pc.za + lm[:, None] * pc.zm + lb[:, None] * pc.zb


def safe_pieces(pc: Pieces, good: np.ndarray) -> Pieces:
    """Rows that failed get a harmless empty-ish piece (their results are discarded)."""
    if np.all(good):
        return pc
    bad = ~good
    y = np.where(bad[:, None], 0.0, pc.y)
    r = np.where(bad[:, None, None], 0.0, pc.r)
    cm = np.where(bad[:, None, None], 0.0, pc.cm)
    cr = np.where(bad[:, None, None], 0.0, pc.cr)
    zm = np.where(bad[:, None], 0.0, pc.zm)
    zero = np.zeros_like(pc.za)
    enc = Iv(np.where(bad[:, None], 0.0, pc.enc.lo), np.where(bad[:, None], 0.0, pc.enc.hi))
    return Pieces(
        pc.rec,
        pc.a,
        pc.b,
        np.where(bad[:, None], zero, pc.za),
        zm,
        np.where(bad[:, None], zero, pc.zb),
        y,
        r,
        cm,
        cr,
        enc,
        pc.box_a,
        pc.box_b,
    )
