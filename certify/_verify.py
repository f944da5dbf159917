"""`verify_step`: certify, refute or leave undecided one flagged step; `verify_steps`: a batch.

Procedure for a record (period [t0, t0 + dt], s = t - t0):

1. Start: the equilibrium of the start configuration at s = 0 nearest the float start pose is
   enclosed by a Krawczyk box Z0 (this defines the kinematic branch followed).
2. Cover [0, dt] by pieces certified by parametric Krawczyk over the l0 of the whole piece
   (halving the piece until it passes); consecutive pieces are chained by a tight box at the
   common time lying in both uniqueness domains, so the branch is one and the same.
3. Events: every zero of every cable's event function over the pieces (`_events`). The
   earliest proven simple crossing changes the configuration; the new configuration is
   certified from the event box on, the changed cable's new sign is proven just after the
   event (the paper's "check at the midpoint", done with the derivative), and the search goes
   on to dt.
4. End: a tight Krawczyk box at s = dt around the mp-refined point, compared with the float
   end pose and configuration.

A record with jump fields (the period starts at a jump of the real rest lengths) is first
followed along the jump's straight rest-length path (`_paths.JumpPath`, parameter lam in
[0, 1]) from the equilibrium before the jump, with the same pieces and event search; the
float pose and configuration after the jump are judged against the enclosure at lam = 1,
which is also the start box of step 2.

Every check runs against a per-step time budget (`_budget`); non-finite inputs are never
certified.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from flint import arb

from ._budget import DEFAULT_TIME_BUDGET, NO_DEADLINE, BudgetExceeded, Deadline
from ._events import Crossing, Unresolved, find_crossings, sign_holds
from ._intervals import ball, inside, lower, precision, upper
from ._kantorovich import kantorovich_test
from ._krawczyk import contract, verify_root
from ._mpnewton import NewtonFailed, float_newton, mp_refine, mp_to_arb
from ._paths import JumpPath, TimePath
from ._record import StepRecord
from ._system import System

CERTIFIED, REFUTED, UNDECIDED = "certified", "refuted", "undecided"


@dataclasses.dataclass(frozen=True)
class Event:
    """A certified configuration change: cable index, direction, absolute time enclosure (s)."""

    cable: int
    direction: str  # 'taut->slack' or 'slack->taut'
    t_lo: float
    t_hi: float


@dataclasses.dataclass(frozen=True)
class Certificate:
    """The outcome of `verify_step` (SI units; boxes rounded outward to float64).

    pose_lower/pose_upper (6,): enclosure at t0 + dt of (p (m), g) with g the Gibbs vector of
    R R0^T (R0 ~ rotation_start; see docs/certify.md); rotation_lower/upper (3, 3): enclosure
    of R. gap: distance of the float end pose from the enclosure (max of position gap in m
    and rotation-matrix entry gap, ~rad), NaN when no enclosure was obtained.
    """

    status: str
    reason: str
    method: str
    precision_bits: int
    time_s: float
    sample_id: int
    step_index: int
    pose_lower: np.ndarray | None
    pose_upper: np.ndarray | None
    rotation_lower: np.ndarray | None
    rotation_upper: np.ndarray | None
    taut_end: np.ndarray | None
    events: tuple[Event, ...]
    gap: float
    position_gap: float
    rotation_gap: float
    start_gap: float
    pose_tolerance: float
    kantorovich: dict
    krawczyk: dict
    jump_events: tuple[Event, ...] = ()
    jump_gap: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        """Flat dict of plain Python values (lists for arrays), JSON / Parquet friendly."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "events":
                out["event_cable"] = [e.cable for e in v]
                out["event_direction"] = [e.direction for e in v]
                out["event_t_lo"] = [e.t_lo for e in v]
                out["event_t_hi"] = [e.t_hi for e in v]
            elif f.name == "jump_events":
                out["jump_event_cable"] = [e.cable for e in v]
                out["jump_event_direction"] = [e.direction for e in v]
                out["jump_event_lam_lo"] = [e.t_lo for e in v]
                out["jump_event_lam_hi"] = [e.t_hi for e in v]
            elif f.name in ("kantorovich", "krawczyk"):
                for k, x in v.items():
                    out[f"{f.name}_{k}"] = x
            elif isinstance(v, np.ndarray):
                out[f.name] = v.ravel().tolist()
            elif v is None:
                out[f.name] = None
            else:
                out[f.name] = v
        return out


class _Undecided(Exception):
    def __init__(self, reason: str, numerical: bool = True):
        super().__init__(reason)
        self.reason = reason
        self.numerical = numerical


@dataclasses.dataclass
class _Piece:
    a: float
    b: float
    box: list  # uniqueness domain
    enc: list  # enclosure over the piece
    z_b: np.ndarray  # float solution at b


def _point_box(system, s: float, z: np.ndarray, dps: int | None):
    """Tight Krawczyk enclosure at the path parameter s around z (float) or its mp refinement."""
    path = system.path
    if dps:
        zm = mp_refine(system, s, z, dps)
        center = [mp_to_arb(x) for x in zm]
    else:
        center = [arb(float(x)) for x in z]
    res = verify_root(system, center, z, path.ball(arb(s)), path.float(s))
    if not res.success:
        raise _Undecided(
            f"no Krawczyk inclusion of the point solution at {_at(system, s)} ({res.reason})"
        )
    return res


def _at(system, s: float) -> str:
    return f"s={s:.6g}" if system.path.kind == "time" else f"lam={s:.6g} of the jump"


def _cover(system, a: float, b: float, z_a: np.ndarray, start_box, opts, figures, clock) -> list:
    """Pieces covering [a, b] with certified boxes; start_box must lie in the first box.

    The first piece tries the whole of [a, b]; the next ones twice the last piece's length;
    a piece is halved until it passes, and never made shorter than
    (path end) * 2**-max_halvings (then: near-singular).
    """
    path = system.path
    pieces: list[_Piece] = []
    lo, z_lo = a, z_a
    first = True
    min_len = path.end * 2.0 ** -opts["max_halvings"]
    last = b - a
    while lo < b:
        reach = b - lo if first else min(b - lo, 2.0 * last)
        h = 0
        while True:
            clock.check()
            hi = b if (h == 0 and reach == b - lo) else lo + reach / 2**h
            try:
                zm = float_newton(system, path.float(0.5 * (lo + hi)), z_lo)
                zh = float_newton(system, path.float(hi), zm)
            except NewtonFailed as exc:
                raise _Undecided(f"float Newton failed ({exc}): near-singular") from exc
            spread = np.maximum(np.abs(zh - zm), np.abs(z_lo - zm))
            if first and start_box is not None:
                ext = np.array(
                    [
                        max(abs(float(x.upper()) - c), abs(float(x.lower()) - c))
                        for x, c in zip(start_box, zm, strict=True)
                    ]
                )
                spread = np.maximum(spread, ext)
            res = verify_root(
                system,
                [arb(float(x)) for x in zm],
                zm,
                path.ball(ball(lo, hi)),
                path.float(0.5 * (lo + hi)),
                spread * 1.5,
            )
            if res.success and first and start_box is not None and not inside(start_box, res.box):
                res = dataclasses.replace(res, success=False)
            if res.success:
                break
            h += 1
            if reach / 2**h < min_len * (1 - 1e-12):
                raise _Undecided(
                    f"Krawczyk failed on [{lo:.6g}, {hi:.6g}] ({path.kind}) after {h - 1} "
                    "halvings: near-singular"
                )
        if not pieces:
            figures.setdefault("halvings", h)
            figures.setdefault("dt_used", hi - lo)
            figures.setdefault("contraction", res.contraction)
        if pieces:
            # chain: a tight box at lo inside both uniqueness domains
            tight = _point_box(system, lo, z_lo, None).enclosure
            if not (inside(tight, pieces[-1].box) and inside(tight, res.box)):
                raise _Undecided(f"could not chain the pieces at {_at(system, lo)}")
        pieces.append(_Piece(lo, hi, res.box, res.enclosure, zh))
        lo, z_lo, first, last = hi, zh, False, hi - lo
    figures["pieces"] = figures.get("pieces", 0) + len(pieces)
    return pieces


def _consistent_sign(system, box, s: float, j: int, taut: bool) -> bool | None:
    """Sign of psi_j at the parameter s over box: True if it matches the configuration, None
    if 0 is not excluded."""
    val = system.psi(box, system.path.ball(arb(s)), j, "arb")
    if val.contains(0):
        return None
    return bool(val > 0) == taut


def _to_cc(old: System, box, new_taut: Sequence[int], s: arb) -> list:
    """Map a box of `old`'s unknowns to `new_taut`'s: rho_k of a newly taut cable = l0_k(s)."""
    l0 = old.path.ball(s)
    rho = dict(zip(old.taut, box[6:], strict=True))
    return list(box[:6]) + [rho[k] if k in rho else l0[k] for k in new_taut]


def _rotation_gap(system, box, r_float: np.ndarray):
    """(lower (3, 3), upper (3, 3), gap): the enclosure of R over the box and the largest
    entrywise distance of r_float from it (inf when r_float has a non-finite entry)."""
    rot = system.rotation(box[3:6], "arb")
    lo = np.array([[lower(x) for x in row] for row in rot])
    hi = np.array([[upper(x) for x in row] for row in rot])
    return lo, hi, _distance(lo, hi, r_float)


def _distance(lo: np.ndarray, hi: np.ndarray, x: np.ndarray) -> float:
    """Largest componentwise distance of x from [lo, hi]; inf if x has a non-finite entry
    (a NaN must never read as 'close')."""
    x = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(x)):
        return math.inf
    return float(np.max(np.maximum(np.maximum(lo - x, x - hi), 0.0)))


def _box_gap(box, x: np.ndarray) -> float:
    lo = np.array([lower(b) for b in box])
    hi = np.array([upper(b) for b in box])
    return _distance(lo, hi, x)


def _start(system, s0: float, z_guess: np.ndarray, taut: np.ndarray, dps: int, where: str):
    """Float root near z_guess at the parameter s0, its tight box, and the proven sign of
    every cable's event function there (consistent with `taut`)."""
    try:
        z0 = float_newton(system, system.path.float(s0), z_guess)
    except NewtonFailed as exc:
        raise _Undecided(f"no equilibrium near the pose {where} ({exc})", numerical=False) from exc
    box = _point_box(system, s0, z0, dps).enclosure
    for j in range(system.m):
        sign = _consistent_sign(system, box, s0, j, bool(taut[j]))
        if sign is None:
            raise _Undecided(f"cable {j} at its slack limit {where} (sign not proven)")
        if not sign:
            raise _Undecided(f"configuration {where} inconsistent for cable {j}", numerical=False)
    return z0, box


def _follow(system, a: float, b: float, z_a, box_a, opts, figures, clock):
    """Certify the branch through box_a at the parameter a up to b along `system.path`.

    Returns (system of the last configuration, its pieces, events as (cable, direction, lo,
    hi) with the parameter enclosure of each configuration change).
    """
    path = system.path
    m = system.m
    min_width = opts["event_min_width"] * path.end
    events: list[tuple] = []
    seg_lo, seg_hi, z_seg, box_seg, pending = a, a, z_a, box_a, None
    for _ in range(opts["max_events"] + 1):
        pieces = _cover(system, seg_lo, b, z_seg, box_seg, opts, figures, clock)
        crossings: list[Crossing] = []
        for j in range(m):
            for ip, pc in enumerate(pieces):
                lo = pc.a
                if pending is not None and j == pending[0] and ip == 0:
                    # the changed cable: its new sign just after the event, by the derivative
                    c = (
                        _sign_window(system, pc, seg_hi, j, pending[1], clock)
                        if pc.b > seg_hi
                        else None
                    )
                    if c is None:
                        raise _Undecided(
                            f"cable {j}: no consistent configuration proven after its event"
                        )
                    lo = c
                try:
                    crossings += find_crossings(
                        system, pc.enc, lo, pc.b, j, min_width, whole_ok=lo == pc.a,
                        check=clock.check,
                    )  # fmt: skip
                except Unresolved as exc:
                    raise _Undecided(str(exc)) from exc
        crossings.sort(key=lambda c: c.lo)
        if not crossings:
            return system, pieces, events
        first = crossings[0]
        if len(crossings) > 1 and crossings[1].lo <= first.hi:
            raise _Undecided("simultaneous events: enclosures overlap", numerical=False)
        if first.lo <= seg_hi and pending is not None:
            raise _Undecided("event enclosure overlaps the previous event", numerical=False)
        taut_now = first.cable in system.taut
        if taut_now == first.rising:
            raise _Undecided(
                f"cable {first.cable}: crossing in the impossible direction", numerical=False
            )
        direction = "taut->slack" if taut_now else "slack->taut"
        events.append((first.cable, direction, first.lo, first.hi))
        s_ev = ball(first.lo, first.hi)
        pc = next(p for p in pieces if p.a <= first.lo <= p.b)
        ev_box = contract(system, pc.enc, path.ball(s_ev), path.float(float(s_ev.mid())))
        if ev_box is None:
            raise _Undecided("empty event box")
        new_taut = sorted(set(system.taut) ^ {first.cable})
        new_sys = system.with_taut(new_taut)
        s_mid = 0.5 * (first.lo + first.hi)
        z_old = float_newton(system, path.float(s_mid), pc.z_b)
        z_new = new_sys.point_from_pose(z_old[:3], z_old[3:6])
        box_seg = _to_cc(system, ev_box, new_taut, s_ev)
        system, seg_lo, seg_hi, z_seg = new_sys, first.lo, first.hi, z_new
        pending = (first.cable, not taut_now)
    raise _Undecided(f"too many events in one {path.kind} path", numerical=False)


def _end_box(system, pieces, s: float, dps: int):
    """Tight box at the end parameter s, proven to be on the followed branch."""
    end = _point_box(system, s, pieces[-1].z_b, dps)
    if not inside(end.enclosure, pieces[-1].box):
        raise _Undecided(f"end box not inside the last piece ({system.path.kind})")
    return end.enclosure


def _taut_mask(system) -> np.ndarray:
    out = np.zeros(system.m, dtype=bool)
    out[list(system.taut)] = True
    return out


def _jump(rec: StepRecord, opts: dict, dps: int, result: dict, clock):
    """Certify the continuation from the equilibrium before the jump to lam = 1.

    Returns (system at lam = 1 with the time path, its tight box, its float point), or None
    when the float pose after the jump is refuted (result holds the verdict).
    """
    m = rec.n_cables
    system = System(rec, [k for k in range(m) if rec.taut_before[k]], path=JumpPath(rec))
    z_guess = system.pose_point(rec.position_before, rec.rotation_before)
    z0, box0 = _start(system, 0.0, z_guess, rec.taut_before, dps, "before the jump")
    jfig: dict = {}
    system, pieces, events = _follow(system, 0.0, 1.0, z0, box0, opts, jfig, clock)
    result["krawczyk"]["jump_pieces"] = jfig.get("pieces", 0)
    enc = _end_box(system, pieces, 1.0, dps)
    result["jump_events"] = tuple(
        Event(k, d, math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf))
        for k, d, lo, hi in events
    )
    taut_after = _taut_mask(system)
    pgap = _box_gap(enc[:3], np.asarray(rec.position_start))
    _, _, rgap = _rotation_gap(system, enc, np.asarray(rec.rotation_start))
    result["start_gap"] = pgap
    result["jump_gap"] = max(pgap, rgap)
    if not np.array_equal(taut_after, rec.taut_start):
        diff = np.flatnonzero(taut_after != rec.taut_start).tolist()
        result["status"] = REFUTED
        result["reason"] = f"wrong cable configuration after the jump (cables {diff})"
        return None
    if not result["jump_gap"] <= opts["pose_tolerance"]:
        result["status"] = REFUTED
        result["reason"] = (
            f"float pose after the jump off the continuation's equilibrium by "
            f"{result['jump_gap']:.3g}"
        )
        return None
    return system.with_path(TimePath(rec)), enc, pieces[-1].z_b


def _run(rec: StepRecord, opts: dict, prec: int, clock) -> dict:
    """One attempt at `prec` bits: the certificate's figures, with its status and reason.

    Where the attempt does not decide (a sign or a configuration not proven, the
    multiprecision Newton failed, the time budget spent), the status is UNDECIDED with the
    reason and the figures found before it stopped, and `retry` says whether twice the
    precision may decide it (a numerical failure)."""
    m = rec.n_cables
    dps = int(prec * 0.30103) + 10
    kraw: dict = {}
    result: dict = {"krawczyk": kraw}  # `_jump` and `_follow` add their figures as they go
    try:
        if rec.has_jump:
            after = _jump(rec, opts, dps, result, clock)
            if after is None:
                return result  # refuted after the jump
            system, start, z0 = after
            for j in range(m):  # the time path's own start check, at the same l0
                if not _consistent_sign(system, start, 0.0, j, bool(rec.taut_start[j])):
                    raise _Undecided(
                        f"cable {j} at its slack limit after the jump (sign not proven)"
                    )
        else:
            system = System(rec, [k for k in range(m) if rec.taut_start[k]])
            z0, start = _start(system, 0.0, system.start_point(), rec.taut_start, dps, "at t0")
            result["start_gap"] = _box_gap(start[:3], np.asarray(rec.position_start))

        if opts["kantorovich"]:
            result["kantorovich"] = _kantorovich_figures(system, z0, start, opts)

        system, pieces, raw = _follow(system, 0.0, rec.dt, z0, start, opts, kraw, clock)
        events = [
            Event(k, d, lower(arb(rec.t0) + arb(lo)), upper(arb(rec.t0) + arb(hi)))
            for k, d, lo, hi in raw
        ]
        enc = _end_box(system, pieces, rec.dt, dps)
        result["events"] = tuple(events)
        taut_end = _taut_mask(system)
        result["taut_end"] = taut_end
        result["pose_lower"] = np.array([lower(x) for x in enc[:6]])
        result["pose_upper"] = np.array([upper(x) for x in enc[:6]])
        rlo, rhi, rgap = _rotation_gap(system, enc, np.asarray(rec.rotation_end))
        pgap = _box_gap(enc[:3], np.asarray(rec.position_end))
        result.update(rotation_lower=rlo, rotation_upper=rhi, position_gap=pgap, rotation_gap=rgap)
        result["gap"] = max(pgap, rgap)
        bad_end = rec.non_finite_end()
        if bad_end:
            result["status"] = REFUTED
            result["reason"] = f"float end pose not finite ({', '.join(bad_end)})"
        elif not np.array_equal(taut_end, rec.taut_end):
            diff = np.flatnonzero(taut_end != rec.taut_end).tolist()
            float_changed = not np.array_equal(rec.taut_end, rec.taut_start)
            kind = "missed event" if events and not float_changed else "wrong configuration"
            result["status"] = REFUTED
            result["reason"] = f"wrong cable configuration at t0+dt (cables {diff}: {kind})"
        elif not result["gap"] <= opts["pose_tolerance"]:
            result["status"] = REFUTED
            result["reason"] = f"float end pose outside the enclosure by {result['gap']:.3g}"
        else:
            result["status"] = CERTIFIED
            result["reason"] = ""
    except _Undecided as exc:
        result.update(status=UNDECIDED, reason=exc.reason, retry=exc.numerical)
    except NewtonFailed as exc:
        result.update(status=UNDECIDED, reason=f"multiprecision Newton failed ({exc})", retry=True)
    except BudgetExceeded:
        result.update(
            status=UNDECIDED, reason=f"time budget: {clock.seconds:g} s spent", retry=False
        )
    return result


def _sign_window(system, pc: _Piece, ev_hi: float, j: int, rising: bool, clock) -> float | None:
    """A parameter c > ev_hi with phi_j' of sign `rising` on [pc.a, c] (None if none found)."""
    c = pc.b
    for _ in range(30):
        clock.check()
        if sign_holds(system, pc.enc, pc.a, c, j, rising):
            return c
        c = ev_hi + 0.5 * (c - ev_hi)
    return None


def _kantorovich_figures(system, z0, start, opts) -> dict:
    rec = system.record
    x0 = [b.mid() for b in start]
    for h in range(opts["max_halvings"] + 1):
        dt_h = rec.dt / 2**h
        k = kantorovich_test(system, x0, system.path.ball(ball(0.0, dt_h)))
        if k.valid:
            break
    return {
        "valid": k.valid,
        "a0": k.a0,
        "b0": k.b0,
        "c": k.c,
        "product": k.product,
        "halvings": h,
        "dt_used": dt_h if k.valid else 0.0,
    }


_EMPTY_KANT = {
    "valid": False,
    "a0": math.nan,
    "b0": math.nan,
    "c": math.nan,
    "product": math.nan,
    "halvings": -1,
    "dt_used": 0.0,
}
_EMPTY_KRAW = {
    "halvings": -1,
    "dt_used": 0.0,
    "contraction": math.nan,
    "pieces": 0,
    "jump_pieces": 0,
}


def verify_step(
    record: StepRecord,
    *,
    pose_tolerance: float = 1e-9,
    precision_bits: int = 128,
    max_precision_bits: int = 512,
    max_halvings: int = 12,
    max_events: int = 4,
    event_min_width: float = 1e-9,
    kantorovich: bool = True,
    time_budget: float | None = DEFAULT_TIME_BUDGET,
) -> Certificate:
    """Rigorously check one step; returns a `Certificate` (certified / refuted / undecided).

    pose_tolerance: m and ~rad, the allowed distance of the float end pose from the
    enclosure. precision_bits / max_precision_bits: first and last arb precision (doubling;
    the mp Newton works at the matching number of digits). max_halvings: how often a piece
    of the period may be halved. event_min_width: smallest time slice of the event search,
    as a fraction of dt (of lam's range for a jump). kantorovich: also run the paper's
    Kantorovich test (figures only). time_budget: s; past it the step is `undecided` with
    reason "time budget ..." (None: no budget; default `DEFAULT_TIME_BUDGET`, 5 s unless
    $CERTIFY_TIME_BUDGET says otherwise).

    A record with a non-finite (or non-positive time constant) model input is `undecided`
    ("invalid input"); one whose float end pose is not finite is `refuted` once the end
    equilibrium is enclosed. A record with jump fields is verified from the equilibrium
    before the jump, along the straight rest-length path to l0_start (docs/certify.md).

    >>> import numpy as np
    >>> from certify._float_fk import cogiro_record
    >>> rec, _ = cogiro_record(np.random.default_rng(0))
    >>> verify_step(rec).status
    'certified'
    """
    opts = dict(
        pose_tolerance=pose_tolerance,
        max_halvings=max_halvings,
        max_events=max_events,
        event_min_width=event_min_width,
        kantorovich=kantorovich,
    )
    t_start = time.perf_counter()
    clock = Deadline(time_budget) if time_budget is not None else NO_DEADLINE
    prec = int(precision_bits)
    bad = record.invalid_inputs()
    while True:
        if bad:
            result = {"status": UNDECIDED, "reason": f"invalid input: {', '.join(bad)}"}
            break
        with precision(prec):
            result = _run(record, opts, prec, clock)
        retry = result.pop("retry", False)
        if not retry or prec * 2 > max_precision_bits:
            if retry:
                result["reason"] += f" (precision limit {prec} bits)"
            break
        prec *= 2
    nan = math.nan
    return Certificate(
        status=result["status"],
        reason=result["reason"],
        method="krawczyk",
        precision_bits=prec,
        time_s=time.perf_counter() - t_start,
        sample_id=record.sample_id,
        step_index=record.step_index,
        pose_lower=result.get("pose_lower"),
        pose_upper=result.get("pose_upper"),
        rotation_lower=result.get("rotation_lower"),
        rotation_upper=result.get("rotation_upper"),
        taut_end=result.get("taut_end"),
        events=result.get("events", ()),
        gap=result.get("gap", nan),
        position_gap=result.get("position_gap", nan),
        rotation_gap=result.get("rotation_gap", nan),
        start_gap=result.get("start_gap", nan),
        pose_tolerance=pose_tolerance,
        kantorovich={**_EMPTY_KANT, **result.get("kantorovich", {})},
        krawczyk={**_EMPTY_KRAW, **result.get("krawczyk", {})},
        jump_events=result.get("jump_events", ()),
        jump_gap=result.get("jump_gap", nan),
    )


def verify_steps(records: Sequence[StepRecord], n_jobs: int = 1, **opts) -> list[Certificate]:
    """`verify_step` over many records in worker processes (joblib loky, never fork).

    Results come in input order and equal the serial ones (except `time_s`).
    """
    if n_jobs == 1 or len(records) <= 1:
        return [verify_step(r, **opts) for r in records]
    from joblib import Parallel, delayed

    return list(
        Parallel(n_jobs=n_jobs, backend="loky")(delayed(verify_step)(r, **opts) for r in records)
    )
