"""The fast pass: the Krawczyk proof of `_verify` in float64 intervals, on whole batches.

For every record of a batch at once (arrays with a leading record axis):

1. Pieces. The path [a, b] (the period, or a jump's lam in [0, 1]) is covered by pieces sized
   per record (`_cover`); each gets the parametric Krawczyk test of `_krawczyk` (`_fastpieces`:
   x~ a float point at the piece's middle, R = float inverse of J at its start, inflation of
   Y = x~ + [-y, y], success when K(Y) - x~ = -R F(x~, L) + (I - R J(Y, L)) [-y, y] lies in
   (-y, y), L the enclosure of l0 over the piece). Consecutive pieces are chained by a box at
   the common parameter, proven to hold the earlier piece's zero, inside the next piece's Y.
   The first piece's Y must hold the given start box (the jump's end box) when there is one.
2. Events (`_fastevents`). Every zero of every cable's event function on the pieces, by
   exclusion or by monotonicity with proven end signs on slices; the earliest crossing
   changes the configuration and the path goes on from its event box in the new
   configuration (new pieces, the changed cable's new sign proven by its derivative just
   after the event). The configuration at the start must be proven. What stays undecided
   (a slice at the last halving, overlapping events, a piece Krawczyk cannot prove) hands
   the record to the ball-arithmetic path; a jump left so is first tried by strong
   monotonicity (`_fastmono`), which needs no event.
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

from ._alloc import tune_allocator
from ._fastevents import float_root, narrow, search, slope
from ._fastiv import Iv, dn, up
from ._fastmono import end_state, prove_jumps
from ._fastpaths import JumpPathV, TimePathV
from ._fastpieces import Pieces, contract, krawczyk_pieces, point_box, quadratic, safe_pieces
from ._fastsys import make_consts, newton, pose_point, psi, rotation
from ._verify import Event

CERTIFIED_CODE, REFUTED_CODE, UNDECIDED_CODE = 0, 1, 2


@dataclasses.dataclass
class _Followed:
    ok: np.ndarray  # (n,) the branch was followed to the end, every event proven
    why: np.ndarray  # (n,) object: reason when not ok
    start: Iv  # (n, 6 + m) enclosure at the path's start
    end: Iv  # (n, 6 + m) enclosure at its end
    z_end: np.ndarray  # (n, 6 + m) float zero at the end
    taut_end: np.ndarray  # (n, m) the configuration proven at the end
    events: list  # per row: [(cable, direction, lo, hi)] (path parameter)


def _nan_iv(shape) -> Iv:
    return Iv(np.full(shape, np.nan), np.full(shape, np.nan))


def _left_sign(taut, ps) -> np.ndarray:
    """Where a float event function has left its configuration's sign (taut: psi > 0)."""
    return np.where(taut, ps < 0, ps > 0)


def _predict_event(cons, path, taut, z_guess, a) -> np.ndarray:
    """A float guess (n,) of where the first cable leaves its configuration's sign on
    [a, path.end] (NaN: none predicted): float Newton at the path's end in the configuration
    taut, then the root of each event function interpolated linearly between a and the end.
    It only sizes the first piece of a cover (`_cover`'s first_len); nothing is proven by it."""
    b = np.asarray(path.end, dtype=float)
    l0a, l0b = path.float(a), path.float(b)
    zb, conv = newton(cons, l0b, z_guess, taut, iters=3, tol=1e-6)
    psa, psb = psi(cons, z_guess, l0a), psi(cons, zb, l0b)
    leaves = _left_sign(taut, psb) & _left_sign(~taut, psa)  # in its sign at a, not at b
    leaves &= conv[:, None]
    with np.errstate(all="ignore"):
        at = a[:, None] + (b - a)[:, None] * (psa / (psa - psb))
    return np.min(np.where(leaves & np.isfinite(at), at, np.inf), axis=1)


def _first_lengths(path, a, lam, opts) -> np.ndarray | None:
    """The first piece's length per row: past the predicted event by `event_margin` of the
    distance to it (the cover then stops there, `stop_at_float_event`), else the whole path."""
    if lam is None:
        return None
    b = np.asarray(path.end, dtype=float)
    h = (lam - a) * (1.0 + opts["event_margin"])
    return np.where(np.isfinite(h) & (h > 0), np.minimum(h, b - a), b - a)


def _cover(cons, path, taut, z_guess, a, need, opts, first_len=None):
    """Pieces covering [a, path.end] for every row, sized per row as in `_verify._cover`:
    the first tries the whole path (or first_len (n,), `_first_lengths`: a float-predicted
    event's distance with a margin), the next a length aimed from the last piece's bound of
    ||I - R J(Y)|| (about proportional to the length; between half and twice the last); a
    piece that fails (or passes with that bound over max_contraction while it may still be
    shortened) is shortened, down to path.end * 2**-max_halvings.

    Returns (ok (n,), Pieces of the rows that passed (rec = row), first-piece row of each row
    in those Pieces (-1 if not ok), start box (n, .) at a, end box (n, .) (a chaining box, not
    yet tight: `_tight_end`), z at the end, last-piece row of each row (-1 if not ok),
    stopped (n,): covered only up to reach (n,), where the float event function of some cable
    had left the configuration's sign (`stop_at_float_event`; the end box is then there))."""
    n_rec, n = z_guess.shape
    b = np.asarray(path.end, dtype=float)
    min_len = b * 2.0 ** -opts["max_halvings"]
    start, end = _nan_iv((n_rec, n)), _nan_iv((n_rec, n))
    ok = np.zeros(n_rec, dtype=bool)
    failed = ~np.all(np.isfinite(z_guess), axis=1)
    z_cur = z_guess.copy()
    cur = np.asarray(a, dtype=float).copy()
    h = b - cur if first_len is None else np.maximum(np.asarray(first_len, float), min_len)
    nd_lo = np.full((n_rec, n), np.inf) if need is None else need.lo.copy()
    nd_hi = np.full((n_rec, n), -np.inf) if need is None else need.hi.copy()
    have_first = np.zeros(n_rec, dtype=bool)
    prev_c = np.full(n_rec, np.inf)  # ||C|| bound of the last piece refused as loose
    count = np.zeros(n_rec, dtype=int)
    kept: list[Pieces] = []
    n_kept = 0
    last_piece = np.full(n_rec, -1)  # row of each row's last piece in the joined Pieces
    stopped = np.zeros(n_rec, dtype=bool)  # covered only up to reach (`stop_at_float_event`)
    reach = np.full(n_rec, np.nan)
    for _ in range(4 * opts["max_halvings"] + 64):
        act = np.flatnonzero(~ok & ~failed)
        if act.size == 0:
            break
        c_t, p_t, tt = cons.take(act), path.take(act), taut[act]
        lo = cur[act]
        last = lo + h[act] >= b[act]
        hi = np.where(last, b[act], lo + h[act])
        good, pc = krawczyk_pieces(c_t, p_t, tt, z_cur[act], lo, hi, Iv(nd_lo[act], nd_hi[act]))
        may_halve = 0.5 * (hi - lo) >= min_len[act]
        # a loose piece (large ||C||) makes every later box and slope loose: halve it while
        # it may be, rather than search events on it
        # the contraction factor of Krawczyk in the norm scaled by Y's radii (unit-free)
        w = np.maximum(pc.y, 1e-300)
        cw = np.einsum("nij,nj->ni", np.abs(pc.cm) + pc.cr, w)
        cnorm = np.max(cw / w, axis=1)
        cap = opts["max_contraction"]
        # ... unless shortening did not help (ill-conditioning rather than motion)
        stuck = cnorm > 0.75 * prev_c[act]
        loose = good & (cnorm > cap) & may_halve & ~stuck
        prev_c[act[loose]] = cnorm[loose]
        good &= ~loose
        # ||C|| grows about linearly with the piece's length: aim the next length at 0.7 cap
        with np.errstate(all="ignore"):
            aim = np.where(np.isfinite(cnorm) & (cnorm > 0), 0.7 * cap / cnorm, 0.5)
        pc = safe_pieces(pc, good)
        edge = _edges(c_t, p_t, tt, pc, hi, good, opts["chain_rounds"])
        good &= np.all(edge.lo <= edge.hi, axis=1) & np.all(np.isfinite(edge.lo), axis=1)
        first_now = good & ~have_first[act]
        pc.box_b = edge
        if np.any(first_now):
            # the start box: the configuration check at a and start_gap
            fi = np.flatnonzero(first_now)
            sb = point_box(
                c_t.take(fi), p_t.take(fi).at(lo[fi]), tt[fi], pc.za[fi], pc.take(fi), 0, 3
            )
            start.lo[act[fi]], start.hi[act[fi]] = sb.lo, sb.hi
            have_first[act[fi]] = True
            pc.box_a = Iv(pc.box_a.lo.copy(), pc.box_a.hi.copy())
            pc.box_a.lo[fi], pc.box_a.hi[fi] = sb.lo, sb.hi
        win = np.flatnonzero(good)
        if win.size:
            rows = act[win]
            prev_c[rows] = np.inf
            count[rows] += 1
            failed[rows[count[rows] >= opts["max_pieces"]]] = True
            piece = pc.take(win)
            piece.rec = rows.copy()
            kept.append(piece)
            last_piece[rows] = n_kept + np.arange(win.size)
            n_kept += win.size
            nd_lo[rows], nd_hi[rows] = edge.lo[win], edge.hi[win]
            z_cur[rows] = pc.zb[win]
            length = hi[win] - lo[win]
            cur[rows] = hi[win]
            fin = last[win]
            if opts["stop_at_float_event"]:
                # a cable whose float event function has left its configuration's sign at
                # the piece's end: the configuration changes on the way, the path will go on
                # from that event; covering on in this configuration would be wasted work
                ps = psi(c_t.take(win), pc.zb[win], p_t.take(win).float(hi[win]))
                flip = np.any(_left_sign(tt[win], ps), axis=1) & ~fin
                stopped[rows[flip]] = True
                reach[rows[flip]] = hi[win][flip]
                fin = fin | flip
            ok[rows[fin]] = True
            end.lo[rows[fin]], end.hi[rows[fin]] = edge.lo[win][fin], edge.hi[win][fin]
            grow = np.clip(aim[win], 0.5, 2.0)
            h[rows] = np.where(fin, 0.0, np.minimum(grow * length, b[rows] - hi[win]))
        lose = np.flatnonzero(~good)
        rows = act[lose]
        shrink = np.clip(aim[lose], 1.0 / 64, 0.5)
        h[rows] = np.maximum(shrink * (hi[lose] - lo[lose]), min_len[rows])
        failed[rows[~may_halve[lose]]] = True
    z_end = np.where(ok[:, None], z_cur, np.nan)
    pieces = Pieces.join(kept) if kept else None
    first = np.full(n_rec, -1)
    if pieces is not None:
        # the first piece of a row is its piece with the smallest start
        order = np.lexsort((pieces.a, pieces.rec))
        rec_sorted = pieces.rec[order]
        head = np.ones(order.size, dtype=bool)
        head[1:] = rec_sorted[1:] != rec_sorted[:-1]
        first[rec_sorted[head]] = order[head]
    return ok, pieces, first, start, end, z_end, last_piece, stopped, reach


def _edges(cons, path, taut, pc: Pieces, hi, good, rounds) -> Iv:
    """Enclosures of the zero at the end `hi` of the pieces that passed (NaN elsewhere), with
    the piece's own C for `rounds` rounds: a box that chains the piece to the next one (it
    must lie inside the next piece's Y). The box at the end of the path is made tight only
    where the path ends there (`_tight_end`, after the event search)."""
    out = _nan_iv(pc.zb.shape)
    idx = np.flatnonzero(good)
    if idx.size:
        sub = pc.take(idx)
        e = point_box(cons.take(idx), path.take(idx).at(hi[idx]), taut[idx], sub.zb, sub, 0, rounds)
        out.lo[idx], out.hi[idx] = e.lo, e.hi
    return out


def _tight_end(cons, path, taut, pc: Pieces, last_piece) -> Iv:
    """The tight enclosure (`point_box`: C formed again on the contracted box where the
    piece's C contracts slowly) of the branch's zero at the end of the path, for rows whose
    last piece is pc row last_piece (all >= 0); it is compared with the float pose."""
    sub = pc.take(last_piece)
    return point_box(cons, path.at(path.end), taut, sub.zb, sub, more=12)


def _window(cons, path, taut, pc: Pieces, first, cable, rising, t_hi):
    """For rows that just changed `cable` (its zero lies before t_hi): the largest
    c = t_hi + (b1 - t_hi) 2^-k (k = 0..8, b1 the end of the row's first piece) such that the
    new configuration's phi' of that cable has the sign `rising` on [a1, c]; NaN if none.
    Then the cable has its new configuration's sign on (zero, c]."""
    rows = np.flatnonzero(cable >= 0)
    c_best = np.full(cable.shape, np.nan)
    if rows.size == 0:
        return c_best
    sp = pc.take(first[rows])
    undone = np.ones(rows.size, dtype=bool)
    for k in range(9):
        idx = np.flatnonzero(undone)
        if idx.size == 0:
            break
        r = rows[idx]
        s_k = sp.take(idx)
        c = np.minimum(s_k.b, t_hi[r] + (s_k.b - t_hi[r]) * 2.0**-k)
        c = np.where(k == 0, s_k.b, c)
        c_r, p_r, t_r = cons.take(s_k.rec), path.take(s_k.rec), taut[s_k.rec]
        mid = 0.5 * s_k.a + 0.5 * c
        e = contract(c_r, p_r.over(s_k.a, c), t_r, quadratic(s_k, mid), s_k.outer(), s_k, 3)
        d = slope(c_r, p_r, t_r, s_k, e, s_k.a, c)[np.arange(idx.size), cable[r]]
        good = np.where(rising[r], d.lo > 0, d.hi < 0) & (c > t_hi[r])
        c_best[r[good]] = c[good]
        undone[idx[good]] = False
    return c_best


def _follow(cons, path, taut0, z_guess, need, opts) -> _Followed:
    """Follow every row's branch from 0 to path.end from the configuration taut0, through
    its configuration changes (at most opts['max_events'] per row)."""
    n_rec, m = taut0.shape
    n = 6 + m
    taut = taut0.copy()
    a = np.zeros(n_rec)
    guess = np.asarray(z_guess, dtype=float).copy()
    need_lo = np.full((n_rec, n), np.inf) if need is None else need.lo.copy()
    need_hi = np.full((n_rec, n), -np.inf) if need is None else need.hi.copy()
    why = np.full(n_rec, "", dtype=object)
    out = _Followed(
        np.zeros(n_rec, dtype=bool), why, _nan_iv((n_rec, n)), _nan_iv((n_rec, n)),
        np.full((n_rec, n), np.nan), taut0.copy(), [[] for _ in range(n_rec)],
    )  # fmt: skip
    changed = np.full(n_rec, -1)  # the cable of the last event, per row
    rising = np.zeros(n_rec, dtype=bool)
    last_hi = np.full(n_rec, -np.inf)
    active = np.arange(n_rec)
    # a segment ends at an event, or where the cover stopped early without one (it then goes
    # on in the same configuration): at most max_events events and as many stops
    for seg in range(2 * opts["max_events"] + 2):
        if active.size == 0:
            break
        c_a, p_a, t_a = cons.take(active), path.take(active), taut[active]
        nd = Iv(need_lo[active], need_hi[active])
        lam = None
        if opts["predict_events"] and path.kind == "jump":
            lam = _predict_event(c_a, p_a, t_a, guess[active], a[active])
        ok, pc, first, start, end, z_end, last_piece, stopped, reach = _cover(
            c_a, p_a, t_a, guess[active], a[active], nd, opts,
            _first_lengths(p_a, a[active], lam, opts),
        )  # fmt: skip
        pc_all = pc
        finite = np.all(np.isfinite(guess[active]), axis=1)
        why[active[~ok & finite]] = "Krawczyk failed (near-singular, or too much motion)"
        why[active[~finite]] = "no finite start point"
        if seg == 0:
            out.start.lo[active], out.start.hi[active] = start.lo, start.hi
            ps = psi(c_a, start, p_a.at(a[active]))
            sign = np.where(t_a, ps.lo > 0, ps.hi < 0)
            bad = ok & ~np.all(sign, axis=1)
            why[active[bad]] = "configuration at the start not proven consistent"
            ok &= ~bad
        # the cable changed at the last event: its new sign by the derivative just after it
        cab = np.where(ok, changed[active], -1)
        c_win = np.full(active.size, np.nan)
        if pc is not None and np.any(cab >= 0):
            c_win = _window(c_a, p_a, t_a, pc, first, cab, rising[active], last_hi[active])
            bad = (cab >= 0) & ~np.isfinite(c_win)
            why[active[bad]] = "no sign of the changed cable proven after its event"
            ok &= ~bad
        if pc is None or not np.any(ok):
            active = np.array([], dtype=int)
            break
        keep = ok[pc.rec]
        pc = pc.take(np.flatnonzero(keep))
        closed = np.zeros((pc.rec.size, m), dtype=bool)
        is_first = np.zeros(pc.rec.size, dtype=bool)
        # first piece of each row: the one with the smallest start among the kept pieces
        order = np.lexsort((pc.a, pc.rec))
        rs = pc.rec[order]
        head = np.ones(order.size, dtype=bool)
        head[1:] = rs[1:] != rs[:-1]
        is_first[order[head]] = True
        extra = []
        for i in np.flatnonzero(is_first & (cab[pc.rec] >= 0)):
            j = cab[pc.rec[i]]
            closed[i, j] = True
            if c_win[pc.rec[i]] < pc.b[i]:
                extra.append((i, j, c_win[pc.rec[i]]))
        start_par = None
        if extra:
            ex = np.array([e[0] for e in extra])
            pc = Pieces.join([pc, pc.take(ex)])
            closed_ex = np.ones((ex.size, m), dtype=bool)
            closed_ex[np.arange(ex.size), [e[1] for e in extra]] = False
            closed = np.concatenate([closed, closed_ex])
            start_par = np.concatenate([pc.a[: pc.a.size - ex.size], [e[2] for e in extra]])
        fail, cr = search(c_a, p_a, t_a, pc, opts["slices"], opts["max_depth"], closed, start_par)
        row_fail = np.zeros(active.size, dtype=bool)
        np.logical_or.at(row_fail, pc.rec, fail)
        why[active[ok & row_fail]] = "event candidate not resolved"
        ok &= ~row_fail
        # every crossing narrowed (interval Newton) before they are compared
        if cr.piece.size:
            sp_all = pc.take(cr.piece)
            rows_all = sp_all.rec
            c_x, p_x = c_a.take(rows_all), p_a.take(rows_all)
            root = float_root(c_x, p_x, sp_all, cr.cable, cr.lo, cr.hi)
            cr.lo, cr.hi = narrow(
                c_x, p_x, t_a[rows_all], sp_all, cr.cable, cr.lo, cr.hi, guess=root
            )
        # per row: the earliest crossing, and whether a second one meets it
        cross_rec = pc.rec[cr.piece]
        has = np.zeros(active.size, dtype=bool)
        has[cross_rec] = True
        # covered up to a float-predicted event that the search did not confirm: go on from
        # there in the same configuration (a new segment, chained by the end box)
        cont = ok & ~has & stopped
        done = ok & ~has & ~stopped
        sel = active[done]
        out.ok[sel] = True
        if sel.size:
            di = np.flatnonzero(done)
            tight = _tight_end(c_a.take(di), p_a.take(di), t_a[di], pc_all, last_piece[di])
            fine = np.all(tight.lo <= tight.hi, axis=1) & np.all(np.isfinite(tight.lo), axis=1)
            out.end.lo[sel], out.end.hi[sel] = tight.lo, tight.hi
            why[sel[~fine]] = "empty end box"
            out.ok[sel[~fine]] = False
        out.z_end[sel] = z_end[done]
        out.taut_end[sel] = t_a[done]
        nxt = []
        for r in np.flatnonzero(ok & has):
            mine = np.flatnonzero(cross_rec == r)
            mine = mine[np.argsort(cr.lo[mine])]
            k0 = mine[0]
            row = active[r]
            if mine.size > 1 and cr.lo[mine[1]] <= cr.hi[k0]:
                why[row] = "simultaneous events (enclosures overlap)"
                continue
            if cr.lo[k0] <= last_hi[row]:
                why[row] = "event enclosure overlaps the previous event"
                continue
            cable = cr.cable[k0]
            if len(out.events[row]) >= opts["max_events"]:
                why[row] = "too many events"
                continue
            if bool(t_a[r, cable]) == bool(cr.rising[k0]):
                why[row] = f"cable {cable}: crossing in the impossible direction"
                continue
            nxt.append((r, k0))
        go_on = []
        for r in np.flatnonzero(cont):
            row = active[r]
            need_lo[row], need_hi[row] = end.lo[r], end.hi[r]
            guess[row] = z_end[r]
            a[row] = reach[r]
            changed[row] = -1
            go_on.append(row)
        if not nxt and not go_on:
            active = np.array([], dtype=int)
            break
        new_active = []
        if nxt:
            rr = np.array([x[0] for x in nxt])
            kk = np.array([x[1] for x in nxt])
            piece_rows = cr.piece[kk]
            sp = pc.take(piece_rows)
            rows_c = sp.rec
            c_n, p_n, t_n = c_a.take(rows_c), p_a.take(rows_c), t_a[rows_c]
            lo, hi = cr.lo[kk], cr.hi[kk]
            box = contract(c_n, p_n.over(lo, hi), t_n, quadratic(sp, 0.5 * lo + 0.5 * hi),
                           sp.outer(), sp, 3)  # fmt: skip
            l_ev = p_n.over(lo, hi)
            for i, r in enumerate(rr):
                row = active[r]
                j = cr.cable[kk[i]]
                if np.any(box.lo[i] > box.hi[i]):
                    why[row] = "empty event box"
                    continue
                was_taut = bool(taut[row, j])
                out.events[row].append(
                    (
                        int(j),
                        "taut->slack" if was_taut else "slack->taut",
                        float(lo[i]),
                        float(hi[i]),
                    )
                )
                blo, bhi = box.lo[i].copy(), box.hi[i].copy()
                if was_taut:  # rho_j becomes the dummy 0
                    blo[6 + j] = bhi[6 + j] = 0.0
                else:  # at the event |A_j B_j| = l0_j: rho_j in l0_j over the event enclosure
                    blo[6 + j], bhi[6 + j] = l_ev.lo[i, j], l_ev.hi[i, j]
                taut[row, j] = not was_taut
                need_lo[row], need_hi[row] = blo, bhi
                guess[row] = 0.5 * blo + 0.5 * bhi
                a[row] = lo[i]
                last_hi[row] = hi[i]
                changed[row], rising[row] = j, not was_taut
                new_active.append(row)
        active = np.array(sorted(new_active + go_on), dtype=int)
    why[active] = "too many events"
    why[out.ok] = ""
    return out


def _monotone_fallback(fj: _Followed, cons, jpath, x_before, taut_before, opts) -> np.ndarray:
    """The jumps the event-locating cover handed on, proven by monotonicity (`_fastmono`)
    where it can: fj's rows are replaced in place (their jump events are not located).
    Returns those rows."""
    rows = np.flatnonzero(~fj.ok & np.all(np.isfinite(x_before), axis=1))
    if rows.size == 0:
        return rows
    res = prove_jumps(cons.take(rows), jpath.take(rows), x_before[rows], taut_before[rows],
                      opts["monotone_options"])  # fmt: skip
    got = rows[res.ok]
    if got.size == 0:
        return got
    end_box, z_end = end_state(cons.take(got), res.end[res.ok], res.x_end[res.ok],
                               res.taut_end[res.ok])  # fmt: skip
    fj.ok[got] = True
    fj.why[got] = ""
    fj.end.lo[got], fj.end.hi[got] = end_box.lo, end_box.hi
    fj.z_end[got] = z_end
    fj.taut_end[got] = res.taut_end[res.ok]
    for i in got:
        fj.events[i] = []
    return got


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
    events: np.ndarray
    jump_events: np.ndarray
    jump_monotone: np.ndarray  # (n,) bool: the jump proven by monotonicity (events not located)


DEFAULT_FAST = {
    "slices": 4,
    "max_depth": 6,
    "max_halvings": 10,
    "max_pieces": 64,
    "max_events": 4,
    "max_contraction": 0.2,
    "retry_contraction": (0.05, 0.02),
    "chain_rounds": 3,
    "stop_at_float_event": True,
    "predict_events": True,
    "event_margin": 0.1,
    "monotone_jumps": True,
    "monotone_options": None,
}


def _retry(reason: str) -> bool:
    """Hand-overs that shorter pieces (tighter boxes and slopes) may resolve."""
    return any(w in reason for w in ("event", "configuration at the start", "sign"))


def _empty_objects(n: int) -> np.ndarray:
    out = np.empty(n, dtype=object)
    for i in range(n):
        out[i] = ()
    return out


def fast_pass(batch, pose_tolerance: float = 1e-9, **opts) -> FastResult:
    """The fast sound pass over a `RecordBatch` (see the module docstring).

    opts: slices (first slices per piece, 4), max_depth (halvings of an undecided slice, 6),
    max_halvings (the shortest piece is the path's length / 2**max_halvings, 10), max_pieces
    (most pieces per path, 64), max_events
    (configuration changes per path, 4), max_contraction (a piece with a larger bound of
    ||I - R J(Y)|| is shortened while it may be, 0.2), retry_contraction (the records left
    are run again with this bound, then what that leaves with the next: (0.05, 0.02); a
    number: one run; None: none), chain_rounds (contraction
    rounds with the piece's C for the box that chains a piece to the next, 3),
    stop_at_float_event (end a cover where a float event function leaves its sign, True;
    docs/certify.md), predict_events (on a jump, size the first piece of a cover by a float
    prediction of the first configuration change, True), event_margin (that piece ends this
    fraction of the distance past the prediction, 0.1), monotone_jumps (a jump the cover
    hands on is tried by the monotonicity proof of `_fastmono`, True), monotone_options
    (its `DEFAULT_MONO` settings, None: those); tune_allocator (raise
    glibc's malloc thresholds once per process, `_alloc`, True: results are the same, the
    pass about twice as fast)."""
    if opts.pop("tune_allocator", True):
        tune_allocator()
    opts = {**DEFAULT_FAST, **opts}
    with np.errstate(all="ignore"):  # inf / NaN are data here: they fail every test
        out = _fast_pass(batch, float(pose_tolerance), opts)
        tight = opts["retry_contraction"]
        steps = () if tight is None else (tight,) if np.isscalar(tight) else tuple(tight)
        for cap in steps:
            # shorter pieces (tighter boxes and slopes) for what the runs before left
            retry = np.flatnonzero(~out.decided & np.array([_retry(r) for r in out.reason], bool))
            if retry.size == 0 or not cap < opts["max_contraction"]:
                continue
            again = _fast_pass(
                batch.take(retry), float(pose_tolerance), {**opts, "max_contraction": cap}
            )
            for f in dataclasses.fields(FastResult):
                getattr(out, f.name)[retry] = getattr(again, f.name)
        return out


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
        _empty_objects(n_rec),
        _empty_objects(n_rec),
        np.zeros(n_rec, dtype=bool),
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
        if opts["monotone_jumps"] and not fj.ok.all():
            mono = _monotone_fallback(fj, cons, jpath, guess[:, :6], tb, opts)
            out.jump_monotone[jr[mono]] = True
        reason[jr[~fj.ok]] = ["jump: " + w for w in fj.why[~fj.ok]]
        okj = fj.ok
        for i in np.flatnonzero(okj):
            out.jump_events[jr[i]] = tuple(
                Event(k, d, float(dn(lo)), float(up(hi))) for k, d, lo, hi in fj.events[i]
            )
        after = fj.taut_end
        diff = okj & np.any(after != batch.taut_start[jr], axis=1)
        for i in np.flatnonzero(diff):
            cables = np.flatnonzero(after[i] != batch.taut_start[jr[i]]).tolist()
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
    proven = ft.taut_end[ok]
    out.taut_end[idx] = proven
    t0 = batch.t0
    for j, i in enumerate(idx):
        evs = ft.events[np.flatnonzero(ok)[j]]
        if evs:
            out.events[i] = tuple(
                Event(k, d, float(dn(t0[i] + lo)), float(up(t0[i] + hi))) for k, d, lo, hi in evs
            )
    pn, pf = _gaps(e.lo[:, :3], e.hi[:, :3], batch.position_end[idx])
    rn, rf = _gaps(rot.lo, rot.hi, batch.rotation_end[idx])
    out.position_gap[idx], out.rotation_gap[idx] = pn, rn
    out.gap[idx], out.gap_upper[idx] = np.maximum(pn, rn), np.maximum(pf, rf)
    no_jump = ~batch.has_jump[idx]
    sg, _ = _gaps(ft.start.lo[ok][:, :3], ft.start.hi[ok][:, :3], batch.position_start[idx])
    out.start_gap[idx[no_jump]] = sg[no_jump]
    fin_p = np.all(np.isfinite(batch.position_end[idx]), axis=1)
    fin_r = np.all(np.isfinite(batch.rotation_end[idx]), axis=(1, 2))
    diff = proven != batch.taut_end[idx]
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
            missed = bool(out.events[i]) and np.array_equal(batch.taut_end[i], ts[ok][j])
            kind = "missed event" if missed else "wrong configuration"
            reason[i] = f"wrong cable configuration at t0+dt (cables {cables}: {kind})"
        else:
            reason[i] = f"float end pose outside the enclosure by {out.gap[i]:.3g}"
    return out


__all__ = ["fast_pass", "FastResult"]
