"""The fast pass: the Krawczyk proof of `_verify` in float64 intervals, on whole batches.

For every record of a batch at once (arrays with a leading record axis):

1. Pieces. The path [a, b] (the period, or a jump's lam in [0, 1]) is covered by 1, 2, 4 or
   8 equal pieces; each piece gets the parametric Krawczyk test of `_krawczyk` (float Newton
   point x~ at the piece's middle, R = float inverse of J(x~), epsilon-inflation of
   Y = x~ + [-y, y], success when K(Y) - x~ = -R F(x~, L) + (I - R J(Y, L)) [-y, y] lies in
   (-y, y), L the enclosure of l0 over the piece). Consecutive pieces are chained by a box at
   the common parameter, proven to hold the earlier piece's zero, inside the next piece's Y.
   The first piece's Y must hold the given start box (the jump's end box) when there is one.
2. No event. Each piece is cut into slices; on a slice S the Krawczyk contraction
   E <- (x~_S - R F(x~_S, L(S)) + C (E - x~_S)) & E with the piece's C = I - R J(Y, L)
   (valid: J(E, L(S)) lies in J(Y, L)) encloses the branch over S; the sign of every
   cable's psi_k over E and L(S) must be proven and match the configuration. Undecided
   slices are halved a few times. A proven wrong sign (an event) or a slice still undecided
   hands the record to the ball-arithmetic path.
3. End. The same contraction at the end parameter (a point l0) gives a tight enclosure of the
   branch's end equilibrium, compared with the float end pose (or the float pose after the
   jump) and configuration.

Outcomes: certified (the float pose is within pose_tolerance of every point of the
enclosure and the configuration matches), refuted (proven wrong configuration, or every
point of the enclosure farther than pose_tolerance, or a non-finite float end pose), or
handed over (`decided` False) with the fast pass's reason. Non-finite inputs are undecided.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._fastiv import Iv, dn, eye_minus_point_times, mr_times, point_times, up
from ._fastpaths import JumpPathV, TimePathV
from ._fastsys import (
    Consts,
    jacobian,
    make_consts,
    newton,
    pose_point,
    psi,
    residual,
    residual_jacobian,
    rotation,
)

CERTIFIED_CODE, REFUTED_CODE, UNDECIDED_CODE = 0, 1, 2


@dataclasses.dataclass
class _Pieces:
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

    def take(self, idx) -> _Pieces:
        return _Pieces(*(getattr(self, f.name)[idx] for f in dataclasses.fields(self)))

    @staticmethod
    def join(parts: list[_Pieces]) -> _Pieces:
        def cat(name):
            vals = [getattr(p, name) for p in parts]
            if isinstance(vals[0], Iv):
                return Iv(
                    np.concatenate([v.lo for v in vals]), np.concatenate([v.hi for v in vals])
                )
            return np.concatenate(vals)

        return _Pieces(*(cat(f.name) for f in dataclasses.fields(_Pieces)))

    def outer(self) -> Iv:
        """An enclosure of the real box Y = zm + [-y, y]."""
        return Iv(dn(self.zm - self.y), up(self.zm + self.y))

    def inner(self) -> tuple[np.ndarray, np.ndarray]:
        """Float bounds inside the real box Y (a float point between them lies in Y)."""
        return up(self.zm - self.y), dn(self.zm + self.y)


def _inverse(jac: np.ndarray) -> np.ndarray:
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
    steps from za with J(guess) (a centre need not be a zero); zb: a chord predictor and
    one Newton step (the end box is tight only around an accurate zero; rows whose step is
    still large get plain Newton). R = J(guess)^-1 (any R is valid for Krawczyk)."""
    l0a, l0m, l0b = path.float(a), path.float(sm), path.float(b)
    f, jg = residual_jacobian(cons, z_guess, l0a, taut)
    r = _inverse(jg)
    za = z_guess - np.einsum("nij,nj->ni", r, f)
    zm = za
    for _ in range(2):
        zm = zm - np.einsum("nij,nj->ni", r, residual(cons, zm, l0m, taut))
    z1 = zm - np.einsum("nij,nj->ni", r, residual(cons, zm, l0b, taut))
    f1, j1 = residual_jacobian(cons, z1, l0b, taut)
    step = _solve(j1, f1)
    zb = z1 - step
    scale = np.maximum(1.0, np.max(np.abs(zb), axis=1))
    big = ~(np.max(np.abs(step), axis=1) <= 1e-12 * scale)
    if np.any(big):
        idx = np.flatnonzero(big)
        zb[idx], _ = newton(cons.take(idx), l0b[idx], zb[idx], taut[idx])
    ok = np.all(np.isfinite(za) & np.isfinite(zm) & np.isfinite(zb), axis=1)
    return za, zm, zb, r, ok


def _krawczyk_pieces(cons, path, taut, z_guess, a, b, need, max_iter: int = 6):
    """One Krawczyk piece [a, b] per row; need: a box (or None) that must lie in Y.

    Returns (ok (n,), _Pieces for every row; rows with ok False hold garbage)."""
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
    pieces = _Pieces(np.arange(n_rec), a, b, za, zm, zb, y_out, r, c_m, c_r, Iv(e_lo, e_hi))
    return done, pieces


def _contract(cons, l0: Iv, taut, center, box: Iv, pc: _Pieces, rounds: int, c=None):
    """Krawczyk contraction rounds E <- K(E) & E inside the pieces' boxes Y: every zero in
    box for the rest lengths l0 stays inside. The centre is moved into Y (the mean-value
    argument needs the segment from it to the zero inside the box where J is enclosed).
    c: (cm, cr) of another valid I - R J (default: the pieces')."""
    lo, hi = pc.inner()
    center = np.minimum(np.maximum(center, lo), hi)
    cm, cr = (pc.cm, pc.cr) if c is None else c
    rf = point_times(pc.r, residual(cons, Iv(center), l0, taut)[..., None])[..., 0]
    e = box
    for _ in range(rounds):
        k = (mr_times(cm, cr, (e - center)[..., None])[..., 0] - rf) + center
        e = k.intersect(e)
    return e


def _point_box(cons, l0: Iv, taut, center, pieces: _Pieces, rounds: int = 8, first: int = 3):
    """Tight enclosure of the piece's zero for the point rest lengths l0 (rows of pieces).

    `first` rounds with the piece's C; where that contracts slowly, C is formed again on the
    small box for `rounds` more (rounds=0: no second stage)."""
    e = _contract(cons, l0, taut, center, pieces.outer(), pieces, first)
    slow = np.any(e.width() > 1e-12 * np.maximum(1.0, np.abs(center)), axis=1)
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
        e2 = _contract(cons.take(idx), l0[idx], taut[idx], cen, sub, pc, rounds, c2)
        e = Iv(e.lo.copy(), e.hi.copy())
        e.lo[idx], e.hi[idx] = e2.lo, e2.hi
    return e


def _quadratic(pc: _Pieces, t: np.ndarray) -> np.ndarray:
    """Interpolation of (a, za), (mid, zm), (b, zb) at t (a float point for each row)."""
    a, b = pc.a, pc.b
    m = 0.5 * a + 0.5 * b
    with np.errstate(invalid="ignore", divide="ignore"):
        la = (t - m) * (t - b) / ((a - m) * (a - b))
        lm = (t - a) * (t - b) / ((m - a) * (m - b))
        lb = (t - a) * (t - m) / ((b - a) * (b - m))
    return la[:, None] * pc.za + lm[:, None] * pc.zm + lb[:, None] * pc.zb


def _exclude(cons, path, taut, pc: _Pieces, slices: int, max_depth: int):
    """Per piece: True when every cable's sign is proven to match its configuration on the
    whole piece (no event); also the pieces with a proven wrong sign somewhere."""
    n_p = pc.rec.shape[0]
    clean = np.ones(n_p, dtype=bool)
    wrong = np.zeros(n_p, dtype=bool)
    # first the whole piece with its Krawczyk enclosure, then `slices` slices, halved on
    frac = np.arange(slices + 1) / slices
    pid = np.arange(n_p)
    lo, hi = pc.a.copy(), pc.b.copy()
    for depth in range(max_depth + 2):
        if pid.size == 0:
            break
        sp = pc.take(pid)
        rec = sp.rec
        cons_s = cons.take(rec)
        tt = taut[rec]
        L = path.take(rec).over(lo, hi)
        if depth == 0:
            e = sp.enc
        else:
            center = _quadratic(sp, 0.5 * lo + 0.5 * hi)
            e = _contract(cons_s, L, tt, center, sp.outer(), sp, 3)
        ps = psi(cons_s, e, L)
        empty = np.any(e.lo > e.hi, axis=1)
        # taut: psi > 0 (|A B| > l0, positive tension) on a branch with rho > 0; slack: psi < 0
        good = np.all(np.where(tt, (ps.lo > 0) & (e.lo[:, 6:] > 0), ps.hi < 0), axis=1) & ~empty
        bad = np.any(np.where(tt, ps.hi < 0, ps.lo > 0), axis=1) & ~empty
        wrong[pid[bad]] = True
        rest = ~good & ~bad
        if depth == max_depth + 1:
            clean[pid[rest | bad]] = False
            break
        clean[pid[bad | empty]] = False
        split = rest & ~empty & ~wrong[pid]
        if depth == 0:
            sel = np.flatnonzero(split)
            k = slices
            pid = np.repeat(pid[sel], k)
            a_, w_ = np.repeat(lo[sel], k), np.repeat(hi[sel] - lo[sel], k)
            last = np.tile(np.arange(k) == k - 1, sel.size)
            lo_new = a_ + w_ * np.tile(frac[:-1], sel.size)
            hi = np.where(last, np.repeat(hi[sel], k), a_ + w_ * np.tile(frac[1:], sel.size))
            lo = lo_new
            continue
        mid = 0.5 * lo[split] + 0.5 * hi[split]
        pid = np.repeat(pid[split], 2)
        lo, hi = (
            np.stack([lo[split], mid], 1).ravel(),
            np.stack([mid, hi[split]], 1).ravel(),
        )
    clean &= ~wrong
    return clean, wrong


@dataclasses.dataclass
class _Followed:
    ok: np.ndarray  # (n,) the branch was followed and proven free of events
    why: np.ndarray  # (n,) object: reason when not ok
    start: Iv  # (n, 6 + m) enclosure at a
    end: Iv  # (n, 6 + m) enclosure at b
    z_end: np.ndarray  # (n, 6 + m) float zero at b


def _follow(cons, path, taut, z_guess, need, opts) -> _Followed:
    """Follow the branch of every row from a (0) to b (path.end) in the configuration taut."""
    n_rec = taut.shape[0]
    n = z_guess.shape[1]
    a = np.zeros(n_rec)
    b = np.asarray(path.end, dtype=float)
    why = np.full(n_rec, "", dtype=object)
    za = np.asarray(z_guess, dtype=float)
    ok = np.all(np.isfinite(za), axis=1)
    why[~ok] = "no finite start point"
    todo = np.flatnonzero(ok)
    start = Iv(np.full((n_rec, n), np.nan), np.full((n_rec, n), np.nan))
    end = Iv(np.full((n_rec, n), np.nan), np.full((n_rec, n), np.nan))
    z_end = np.full((n_rec, n), np.nan)
    done = np.zeros(n_rec, dtype=bool)
    n_pieces = 1
    while todo.size and n_pieces <= opts["max_pieces"]:
        c_t, p_t, tt = cons.take(todo), path.take(todo), taut[todo]
        ok_t = np.ones(todo.size, dtype=bool)
        parts = []
        z_lo = za[todo]
        nd = None if need is None else need[todo]
        h = (b[todo] - a[todo]) / n_pieces
        first_box = None
        for i in range(n_pieces):
            lo = a[todo] + i * h
            hi = b[todo] if i == n_pieces - 1 else a[todo] + (i + 1) * h
            good, pc = _krawczyk_pieces(c_t, p_t, tt, z_lo, lo, hi, nd)
            ok_t &= good
            pc_safe = _safe(pc, good)
            if i == 0:
                za_safe = np.where(good[:, None], pc.za, 0.0)
                # the start box only serves start_gap: two rounds, no second stage
                first_box = _point_box(c_t, p_t.at(lo), tt, za_safe, pc_safe, 0, 2)
            edge = _point_box(c_t, p_t.at(hi), tt, np.where(good[:, None], pc.zb, 0.0), pc_safe)
            ok_t &= np.all(edge.lo <= edge.hi, axis=1) & np.all(np.isfinite(edge.lo), axis=1)
            parts.append(pc)
            nd, z_lo = edge, np.where(good[:, None], pc.zb, z_lo)
        flat = _Pieces.join(parts)
        clean, wrong = _exclude(
            c_t, p_t, tt, _safe(flat, np.tile(ok_t, n_pieces)), opts["slices"], opts["max_depth"]
        )
        clean_rec = np.all(clean.reshape(n_pieces, todo.size), axis=0)
        wrong_rec = np.any(wrong.reshape(n_pieces, todo.size), axis=0)
        win = ok_t & clean_rec
        sel = todo[win]
        done[sel] = True
        start.lo[sel], start.hi[sel] = first_box.lo[win], first_box.hi[win]
        end.lo[sel], end.hi[sel] = nd.lo[win], nd.hi[win]
        z_end[sel] = z_lo[win]
        why[todo[ok_t & wrong_rec]] = "event candidate (a sign change of an event function)"
        why[todo[ok_t & ~clean_rec & ~wrong_rec]] = "event candidate not excluded"
        why[todo[~ok_t]] = f"Krawczyk failed with {n_pieces} piece(s)"
        # more pieces only where Krawczyk failed (an event candidate goes to the arb path)
        todo = todo[~ok_t]
        n_pieces *= 2
    why[done] = ""
    return _Followed(done, why, start, end, z_end)


def _safe(pc: _Pieces, good: np.ndarray) -> _Pieces:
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
    return _Pieces(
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
    )


# -- gaps ----------------------------------------------------------------------------------
def _gaps(box_lo, box_hi, x):
    """(near, far) (n,): a lower bound of the distance of x from the box, and an upper bound
    of the distance of x from every point of it (max norm); inf for a non-finite x."""
    x = np.asarray(x, dtype=float)
    axes = tuple(range(1, x.ndim))
    near = np.maximum(np.max(np.maximum(dn(box_lo - x), dn(x - box_hi)), axis=axes), 0.0)
    far = np.max(np.maximum(up(box_hi - x), up(x - box_lo)), axis=axes)
    finite = np.all(np.isfinite(x), axis=axes)
    return np.where(finite, near, np.inf), np.where(finite, far, np.inf)


@dataclasses.dataclass
class FastResult:
    """Per-record outcome of the fast pass (arrays with a leading record axis).

    status: CERTIFIED_CODE / REFUTED_CODE / UNDECIDED_CODE; decided: False where the record
    goes to the ball-arithmetic path (status then UNDECIDED_CODE, reason the fast pass's).
    Boxes as in `Certificate` (NaN where none); gap / position_gap / rotation_gap: lower
    bounds of the distance of the float end pose from the enclosure; gap_upper: the largest
    distance to a point of it; start_gap, jump_gap as in `Certificate`.
    """

    status: np.ndarray
    decided: np.ndarray
    reason: np.ndarray
    pose_lower: np.ndarray
    pose_upper: np.ndarray
    rotation_lower: np.ndarray
    rotation_upper: np.ndarray
    taut_end: np.ndarray
    gap: np.ndarray
    gap_upper: np.ndarray
    position_gap: np.ndarray
    rotation_gap: np.ndarray
    start_gap: np.ndarray
    jump_gap: np.ndarray


DEFAULT_FAST = {"slices": 4, "max_depth": 6, "max_pieces": 8}


def fast_pass(batch, pose_tolerance: float = 1e-9, **opts) -> FastResult:
    """The fast sound pass over a `RecordBatch` (see the module docstring).

    opts: slices (first slices per piece, 4), max_depth (halvings of an undecided slice, 6),
    max_pieces (most pieces per path, 8)."""
    opts = {**DEFAULT_FAST, **opts}
    with np.errstate(all="ignore"):  # inf / NaN are data here: they fail every test
        return _fast_pass(batch, float(pose_tolerance), opts)


def _fast_pass(batch, pose_tolerance: float, opts: dict) -> FastResult:
    n_rec = len(batch)
    m = batch.n_cables
    nan = np.nan
    status = np.full(n_rec, UNDECIDED_CODE, dtype=np.int8)
    decided = np.zeros(n_rec, dtype=bool)
    reason = np.full(n_rec, "", dtype=object)
    out = FastResult(
        status,
        decided,
        reason,
        np.full((n_rec, 6), nan),
        np.full((n_rec, 6), nan),
        np.full((n_rec, 3, 3), nan),
        np.full((n_rec, 3, 3), nan),
        np.zeros((n_rec, m), dtype=bool),
        np.full(n_rec, nan),
        np.full(n_rec, nan),
        np.full(n_rec, nan),
        np.full(n_rec, nan),
        np.full(n_rec, nan),
        np.full(n_rec, nan),
    )
    invalid = batch.invalid_inputs()
    for i in np.flatnonzero([bool(x) for x in invalid]):
        decided[i] = True
        reason[i] = f"invalid input: {', '.join(invalid[i])}"
    active = np.flatnonzero(~decided)
    if active.size == 0:
        return out
    cons_all = make_consts(
        batch.exit_points,
        batch.platform_points,
        batch.centre_of_mass,
        batch.mass,
        batch.gravity,
        np.where(decided[:, None], 1.0, batch.stiffness),
        np.where(decided[:, None, None], np.eye(3), batch.rotation_start),
    )
    tpath_all = TimePathV(
        batch.l0_start,
        batch.velocity_start,
        batch.order,
        np.where(decided[:, None], 1.0, batch.time_constant),
        batch.dt,
    )
    long = active[~tpath_all.usable[active]]
    reason[long] = "period longer than the actuator time constant"
    active = active[tpath_all.usable[active]]
    start_need = {}  # record -> row of the jump's end box
    # ---- the jump ----------------------------------------------------------------------
    jr = active[batch.has_jump[active]]
    if jr.size:
        cons = cons_all.take(jr)
        jpath = JumpPathV(batch.l0_before[jr], batch.l0_start[jr])
        tb = batch.taut_before[jr]
        guess = pose_point(cons, batch.position_before[jr], batch.rotation_before[jr], tb)
        fj = _follow(cons, jpath, tb, guess, None, opts)
        reason[jr[~fj.ok]] = ["jump: " + w for w in fj.why[~fj.ok]]
        okj = fj.ok
        diff = okj & np.any(tb != batch.taut_start[jr], axis=1)
        for i in np.flatnonzero(diff):
            cables = np.flatnonzero(tb[i] != batch.taut_start[jr[i]]).tolist()
            status[jr[i]], decided[jr[i]] = REFUTED_CODE, True
            reason[jr[i]] = f"wrong cable configuration after the jump (cables {cables})"
        e = fj.end
        pn, pf = _gaps(e.lo[:, :3], e.hi[:, :3], batch.position_start[jr])
        rot = rotation(cons, e[:, 3:6])
        rn, rf = _gaps(rot.lo, rot.hi, batch.rotation_start[jr])
        out.start_gap[jr[okj]] = pn[okj]
        out.jump_gap[jr[okj]] = np.maximum(pn, rn)[okj]
        near, far = np.maximum(pn, rn), np.maximum(pf, rf)
        off = okj & ~diff & (near > pose_tolerance)
        for i in np.flatnonzero(off):
            status[jr[i]], decided[jr[i]] = REFUTED_CODE, True
            reason[jr[i]] = (
                f"float pose after the jump off the continuation's equilibrium by {near[i]:.3g}"
            )
        unclear = okj & ~diff & ~off & ~(far <= pose_tolerance)
        reason[jr[unclear]] = "jump: pose gap within the enclosure's width of the tolerance"
        go = okj & ~diff & ~off & ~unclear
        for i in np.flatnonzero(go):
            start_need[jr[i]] = (e.lo[i], e.hi[i], fj.z_end[i])
        active = np.setdiff1d(active, jr[~go])
    if active.size == 0:
        return out
    # ---- the period --------------------------------------------------------------------
    cons = cons_all.take(active)
    tpath = tpath_all.take(active)
    ts = batch.taut_start[active]
    guess = pose_point(cons, batch.position_start[active], batch.rotation_start[active], ts)
    need = None
    if start_need:
        n = 6 + m
        # rows without a jump: an empty box, inside every Y
        lo = np.full((active.size, n), np.inf)
        hi = np.full((active.size, n), -np.inf)
        for row, i in enumerate(active):
            if i in start_need:
                lo[row], hi[row], guess[row] = start_need[i]
        need = Iv(lo, hi)
    ft = _follow(cons, tpath, ts, guess, need, opts)
    reason[active[~ft.ok]] = list(ft.why[~ft.ok])
    ok = ft.ok
    idx = active[ok]
    e = ft.end[ok]
    cons_ok = cons.take(np.flatnonzero(ok))
    out.pose_lower[idx], out.pose_upper[idx] = e.lo[:, :6], e.hi[:, :6]
    rot = rotation(cons_ok, e[:, 3:6])
    out.rotation_lower[idx], out.rotation_upper[idx] = rot.lo, rot.hi
    out.taut_end[idx] = ts[ok]
    pn, pf = _gaps(e.lo[:, :3], e.hi[:, :3], batch.position_end[idx])
    rn, rf = _gaps(rot.lo, rot.hi, batch.rotation_end[idx])
    out.position_gap[idx], out.rotation_gap[idx] = pn, rn
    out.gap[idx], out.gap_upper[idx] = np.maximum(pn, rn), np.maximum(pf, rf)
    no_jump = ~batch.has_jump[idx]
    sg, _ = _gaps(ft.start.lo[ok][:, :3], ft.start.hi[ok][:, :3], batch.position_start[idx])
    out.start_gap[idx[no_jump]] = sg[no_jump]
    fin_p = np.all(np.isfinite(batch.position_end[idx]), axis=1)
    fin_r = np.all(np.isfinite(batch.rotation_end[idx]), axis=(1, 2))
    diff = ts[ok] != batch.taut_end[idx]
    wrong = np.any(diff, axis=1)
    far = out.gap[idx] > pose_tolerance
    cert = fin_p & fin_r & ~wrong & ~far & (out.gap_upper[idx] <= pose_tolerance)
    status[idx[cert]], decided[idx[cert]] = CERTIFIED_CODE, True
    unclear = fin_p & fin_r & ~wrong & ~far & ~cert
    reason[idx[unclear]] = "end pose gap within the enclosure's width of the tolerance"
    for j in np.flatnonzero(~(fin_p & fin_r) | wrong | far):
        i = idx[j]
        status[i], decided[i] = REFUTED_CODE, True
        if not (fin_p[j] and fin_r[j]):
            names = [
                n for n, f in (("position_end", fin_p[j]), ("rotation_end", fin_r[j])) if not f
            ]
            reason[i] = f"float end pose not finite ({', '.join(names)})"
        elif wrong[j]:
            cables = np.flatnonzero(diff[j]).tolist()
            reason[i] = f"wrong cable configuration at t0+dt (cables {cables}: wrong configuration)"
        else:
            reason[i] = f"float end pose outside the enclosure by {out.gap[i]:.3g}"
    return out


__all__ = ["fast_pass", "FastResult", "Consts"]
