"""Soundness of both passes: wrong records never certified, the passes agree on real records,
enclosures hold an independent 50-digit root; the jump certified by continuation in l0."""

from __future__ import annotations

import dataclasses
import pathlib

import mpmath
import numpy as np
import pytest
from _mpref import inside_box, reference_pose

import certify
from certify._float_fk import (
    PAPER_CASE2_STIFFNESS,
    Robot,
    cable_lengths,
    cogiro_jump_record,
    cogiro_paper_robot,
    cogiro_record,
    make_record,
    min_norm_tensions,
    rotvec_matrix,
    solve_fk,
)

DATA = pathlib.Path(__file__).resolve().parents[1] / "data" / "certify_case2_records.npz"
JUMPS = DATA.with_name("certify_case2_jumps.npz")
MAIN_JOB = DATA.with_name("certify_case2_main_job.npz")


def _fast(records):
    """The fast pass's (status names, decided, reasons, result) on a list of records."""
    fr = certify.fast_pass(certify.RecordBatch.from_records(records))
    names = [certify.STATUS_NAMES[s] for s in fr.status]
    return names, fr.decided, fr.reason, fr


def _fast_box_has(fr, i, p, r) -> bool:
    """The fast pass's end enclosure of record i holds the mp pose (p, R)."""

    class _Box:
        pose_lower, pose_upper = fr.pose_lower[i], fr.pose_upper[i]
        rotation_lower, rotation_upper = fr.rotation_lower[i], fr.rotation_upper[i]

    return inside_box(_Box, p, r)


# -- fault injection ----------------------------------------------------------------------
def _missed_event_record():
    rec, _ = cogiro_record(np.random.default_rng(5), event="taut->slack", slack_cable=1)
    robot = Robot(rec.exit_points, rec.platform_points, rec.stiffness, rec.mass)
    p, r = solve_fk(
        robot, rec.l0_at(rec.dt), rec.taut_start, rec.position_start, rec.rotation_start
    )  # a float engine that ignored the event
    return dataclasses.replace(rec, position_end=p, rotation_end=r, taut_end=rec.taut_start)


def _flipped_equilibria(l0):
    """Two consistent far equilibria of the paper's CoGiRo at rest lengths l0: the platform
    upside down with the even cables slack (found by Newton from flipped starts)."""
    robot = cogiro_paper_robot(PAPER_CASE2_STIFFNESS)
    taut = np.array([0, 1, 0, 1, 0, 1, 0, 1], dtype=bool)
    out = []
    for deg in (35.0, -36.0):
        th = np.radians(deg)
        axis = np.array([np.cos(th), np.sin(th), 0.0])
        p, r = solve_fk(robot, l0, taut, np.array([0.0, 0.0, 4.0]), rotvec_matrix(np.pi * axis))
        gap = cable_lengths(robot, p, r) - l0
        assert np.all(np.where(taut, gap > 0, gap < 0)), "not a consistent equilibrium"
        out.append((p, r))
    return robot, taut, out


def _far_jump_records():
    """Jumps that landed on a far equilibrium: (a) same configuration, another equilibrium;
    (b) from the all-taut pose near (0, 0, 2) onto the flipped one. Each record is
    consistent but for the jump (its period is this engine's float result from there)."""
    robot0 = cogiro_paper_robot(PAPER_CASE2_STIFFNESS)
    p0, r0 = np.array([0.0, 0.0, 2.0]), np.eye(3)
    l0 = cable_lengths(robot0, p0, r0) - min_norm_tensions(robot0, p0, r0) / robot0.stiffness
    robot, alt, ((pa, ra), (pb, rb)) = _flipped_equilibria(l0)
    rng = np.random.default_rng(3)
    l0_after = l0 + rng.uniform(-1e-6, 1e-6, 8)
    order = rng.uniform(-5e-3, 5e-3, 8)
    out = []
    for before, taut_before, after in [
        ((pa, ra), alt, (pb, rb)),  # (a)
        ((p0, r0), np.ones(8, dtype=bool), (pa, ra)),  # (b)
    ]:
        ps, rs = solve_fk(robot, l0_after, alt, *after)  # the (wrong) float pose after it
        rec, _ = make_record(robot, ps, rs, l0_after, order, order, alt)
        out.append(
            dataclasses.replace(
                rec,
                l0_before=l0,
                position_before=before[0],
                rotation_before=before[1],
                taut_before=taut_before,
            )
        )
    return out


@pytest.fixture(scope="module")
def faults():
    base = [cogiro_record(np.random.default_rng(30 + i))[0] for i in range(3)]
    a, b, c = base
    taut = c.taut_end.copy()
    taut[4] = False
    far_same, far_other = _far_jump_records()
    return {
        "position off 1e-6 m": dataclasses.replace(
            a, position_end=a.position_end + np.array([1e-6, 0.0, 0.0])
        ),
        "rotation off 1e-6 rad": dataclasses.replace(
            b, rotation_end=rotvec_matrix(np.array([0.0, 1e-6, 0.0])) @ b.rotation_end
        ),
        "one cable flipped": dataclasses.replace(c, taut_end=taut),
        "skipped event": _missed_event_record(),
        "jump onto a far equilibrium (same configuration)": far_same,
        "jump onto a far equilibrium (other configuration)": far_other,
    }


@pytest.fixture(scope="module")
def fault_results(faults):
    """Both passes on every fault: (names, fast statuses, decided, reasons, fast result,
    arb certificates)."""
    names = list(faults)
    fast, decided, reasons, fr = _fast(list(faults.values()))
    arb = [certify.verify_step(faults[n], kantorovich=False) for n in names]
    return names, fast, decided, reasons, fr, arb


def test_faults_never_certified_by_either_pass(fault_results):
    names, fast, decided, reasons, _, arb = fault_results
    for i, name in enumerate(names):
        assert fast[i] in ("refuted", "undecided"), (name, reasons[i])
        assert arb[i].status in (certify.REFUTED, certify.UNDECIDED), (name, arb[i].reason)
        if decided[i] and arb[i].status != certify.UNDECIDED:
            assert fast[i] == arb[i].status, name  # where both decide, they agree
    # the plain ones are refuted outright by both, with the gap found
    for i in range(3):
        assert decided[i] and fast[i] == "refuted" and arb[i].status == "refuted", names[i]
    i = names.index("skipped event")
    assert arb[i].status == "refuted" and "missed event" in arb[i].reason
    assert fast[i] == "refuted" and "missed event" in reasons[i]


def test_far_jump_refuted(fault_results):
    """The continuation from the pose before the jump exposes the far landing: refuted by the
    arb path (by the pose for the same configuration, by the configuration else); the fast
    pass refutes the second and hands the first on (the upside-down platform moves too far
    over the jump for its pieces) or refutes it too."""
    names, fast, decided, reasons, fr, arb = fault_results
    same = names.index("jump onto a far equilibrium (same configuration)")
    other = names.index("jump onto a far equilibrium (other configuration)")
    assert fast[same] in ("refuted", "undecided") and (fast[same] == "refuted") == decided[same]
    assert decided[other] and fast[other] == "refuted"
    assert "wrong cable configuration after the jump" in reasons[other]
    assert arb[same].status == certify.REFUTED and "off the continuation" in arb[same].reason
    assert arb[same].jump_gap > 0.1  # metres apart
    assert arb[other].status == certify.REFUTED and "after the jump" in arb[other].reason


# -- jumps -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def jumps():
    out = {}
    for seed in (0, 1):
        out[("plain", seed)] = cogiro_jump_record(np.random.default_rng(seed))
    out[("taut->slack", 0)] = cogiro_jump_record(
        np.random.default_rng(0), event="taut->slack", cable=1
    )
    out[("slack->taut", 1)] = cogiro_jump_record(
        np.random.default_rng(1), event="slack->taut", cable=1
    )
    return out


def test_jump_without_event_certified_by_both(jumps):
    recs = [jumps[("plain", s)][0] for s in (0, 1)]
    fast, decided, reasons, fr = _fast(recs)
    for i, rec in enumerate(recs):
        c = certify.verify_step(rec, kantorovich=False)
        assert c.status == certify.CERTIFIED and c.jump_events == (), c.reason
        assert c.jump_gap < 1e-12 and c.krawczyk["jump_pieces"] >= 1
        assert decided[i] and fast[i] == "certified", reasons[i]
        assert fr.jump_gap[i] < 1e-12


def _overlap(e, f) -> bool:
    return (
        (e.cable, e.direction) == (f.cable, f.direction) and e.t_lo <= f.t_hi and f.t_lo <= e.t_hi
    )


@pytest.mark.parametrize("kind", [("taut->slack", 0), ("slack->taut", 1)])
def test_jump_with_event_certified_by_both_with_the_true_parameter(jumps, kind, monkeypatch):
    rec, float_events, _ = jumps[kind]
    assert [(e[0], e[2]) for e in float_events] == [(1, kind[0])]
    c = certify.verify_step(rec, kantorovich=False)
    assert c.status == certify.CERTIFIED, c.reason
    (ev,) = c.jump_events
    assert (ev.cable, ev.direction) == (1, kind[0])
    assert 0 < ev.t_lo <= ev.t_hi < 1 and ev.t_hi - ev.t_lo < 1e-12
    assert abs(float_events[0][1] - 0.5 * (ev.t_lo + ev.t_hi)) < 1e-8  # the float bisection
    true_lam = 0.5 * (ev.t_lo + ev.t_hi)  # within 1e-12 of the zero
    fast, decided, reasons, fr = _fast([rec])
    assert decided[0] and fast[0] == "certified", reasons[0]
    (fe,) = fr.jump_events[0]
    assert _overlap(fe, ev) and fe.t_hi - fe.t_lo < 1e-5
    assert fe.t_lo <= true_lam <= fe.t_hi
    assert fr.events[0] == ()
    # the narrowing's first expansion point is a float guess of the zero; any point of the
    # slice is valid: from the slice's ends, and with no predicted first piece, the
    # enclosure still holds the zero
    worst = [lambda *a: a[4], lambda *a: a[5]]  # float_root(cons, path, pc, cable, lo, hi)
    for guess in worst:
        monkeypatch.setattr(certify._fast, "float_root", guess)
        fr = certify.fast_pass(certify.RecordBatch.from_records([rec]), predict_events=False)
        assert fr.decided[0] and fr.status[0] == certify._fast.CERTIFIED_CODE, fr.reason[0]
        (fe,) = fr.jump_events[0]
        assert (fe.cable, fe.direction) == (1, kind[0]) and fe.t_lo <= true_lam <= fe.t_hi


def _psi_mp(rec, s, taut, cable):
    """|A B| - l0 of a cable at t0 + s on the 50-digit equilibrium of configuration taut."""
    p, r = reference_pose(rec, s, taut, rec.position_start, rec.rotation_start)
    with mpmath.workdps(50):
        b = r * mpmath.matrix([mpmath.mpf(float(x)) for x in rec.platform_points[cable]])
        a = mpmath.matrix([mpmath.mpf(float(x)) for x in rec.exit_points[cable]])
        d = a - mpmath.matrix(p) - b
        u, vc, v0 = (
            mpmath.mpf(float(x[cable])) for x in (rec.time_constant, rec.order, rec.velocity_start)
        )
        l0 = (
            mpmath.mpf(float(rec.l0_start[cable]))
            + vc * s
            + (v0 - vc) * u * (-mpmath.expm1(-s / u))
        )
        return mpmath.norm(d) - l0


@pytest.mark.parametrize("kind,cable", [("taut->slack", 7), ("slack->taut", 6)])
def test_period_event_found_by_both_with_the_true_time_inside(kind, cable):
    rec, float_events = cogiro_record(np.random.default_rng(5), event=kind, slack_cable=cable)
    assert [(e[0], e[2]) for e in float_events] == [(cable, kind)]
    c = certify.verify_step(rec, kantorovich=False)
    fast, decided, reasons, fr = _fast([rec])
    assert c.status == certify.CERTIFIED and decided[0] and fast[0] == "certified", reasons[0]
    (ev,), (fe,) = c.events, fr.events[0]
    assert _overlap(fe, ev)
    # 50 digits: the event function changes sign across the fast enclosure
    lo, hi = (mpmath.mpf(t) - mpmath.mpf(rec.t0) for t in (fe.t_lo, fe.t_hi))
    before, after = _psi_mp(rec, lo, rec.taut_start, cable), _psi_mp(rec, hi, rec.taut_start, cable)
    if kind == "taut->slack":
        assert before > 0 > after
    else:
        assert before < 0 < after
    p, r = reference_pose(rec, rec.dt, rec.taut_end, rec.position_end, rec.rotation_end)
    assert _fast_box_has(fr, 0, p, r)


def test_main_job_like_jumps_by_both():
    """Jumps of about a millimetre (the main job's measurement errors) on real records: the
    fast pass certifies every one, with configuration changes on the way whose count per
    cable has the parity of its change across the jump; the arb path agrees (on the
    cheaper ones: it takes seconds per jump)."""
    batch = certify.RecordBatch.load(JUMPS)
    fr = certify.fast_pass(batch)
    assert np.all(fr.decided) and np.all(fr.status == 0), list(fr.reason)
    assert sum(len(e) for e in fr.jump_events) >= 5
    for i in range(len(batch)):
        flips = np.zeros(batch.n_cables, dtype=int)
        for ev in fr.jump_events[i]:
            flips[ev.cable] += 1
            assert 0 < ev.t_lo <= ev.t_hi < 1
        np.testing.assert_array_equal(flips % 2 == 1, batch.taut_before[i] != batch.taut_start[i])
        assert fr.jump_gap[i] < 1e-11
    res = certify.certify_batch(batch.take([0, 4]))  # the batch entry point reports them
    assert [len(e) for e in res.jump_events] == [len(fr.jump_events[0]), len(fr.jump_events[4])]
    assert res.counts() == {"certified": 2, "refuted": 0, "undecided": 0}
    for i in (5, 6, 7):
        c = certify.verify_step(batch.record(i), kantorovich=False, time_budget=30.0)
        assert c.status == certify.CERTIFIED, c.reason
        assert len(c.jump_events) == len(fr.jump_events[i])
        assert all(_overlap(e, f) for e, f in zip(c.jump_events, fr.jump_events[i], strict=True))


def test_main_job_records_with_their_real_jump_by_both():
    """48 flagged steps as the main job certifies them (its engine's records, each with the
    real jump of the rest lengths at its measurement, 1 mm or so; all 48 change
    configuration across it): the fast pass certifies every one, each configuration change
    on the way of the parity the record shows; the arb path agrees on two of them."""
    batch = certify.RecordBatch.load(MAIN_JOB)
    assert np.all(batch.has_jump) and len(batch) == 48
    fr = certify.fast_pass(batch)
    assert np.all(fr.decided) and np.all(fr.status == 0), list(fr.reason)
    for i in range(len(batch)):
        flips = np.zeros(batch.n_cables, dtype=int)
        for ev in fr.jump_events[i]:
            flips[ev.cable] += 1
        np.testing.assert_array_equal(flips % 2 == 1, batch.taut_before[i] != batch.taut_start[i])
    assert np.max(fr.gap_upper) < 1e-12 and np.max(fr.jump_gap) < 1e-11
    for i in (0, 1):
        c = certify.verify_step(batch.record(i), kantorovich=False, time_budget=60.0)
        assert c.status == certify.CERTIFIED, c.reason
        assert all(_overlap(e, f) for e, f in zip(c.jump_events, fr.jump_events[i], strict=True))


def test_jump_start_off_the_continuation_refuted(jumps):
    rec = jumps[("plain", 0)][0]
    moved = dataclasses.replace(rec, position_start=rec.position_start + np.array([0, 0, 1e-6]))
    fast, decided, reasons, _ = _fast([moved])
    assert decided[0] and fast[0] == "refuted" and "jump" in reasons[0]
    c = certify.verify_step(moved, kantorovich=False)
    assert c.status == certify.REFUTED and 0.9e-6 < c.jump_gap < 1.1e-6
    taut = rec.taut_start.copy()
    taut[2] = False
    wrong = dataclasses.replace(rec, taut_start=taut, taut_end=taut)
    fast, decided, reasons, _ = _fast([wrong])
    assert decided[0] and fast[0] == "refuted" and "after the jump" in reasons[0]
    c = certify.verify_step(wrong, kantorovich=False)
    assert c.status == certify.REFUTED and "after the jump" in c.reason


# -- real records -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def real():
    return certify.RecordBatch.load(DATA)


@pytest.fixture(scope="module")
def real_results(real):
    fr = certify.fast_pass(real)
    arb = [certify.verify_step(real.record(i), kantorovich=False) for i in range(len(real))]
    return fr, arb


def test_passes_agree_on_real_records(real, real_results):
    fr, arb = real_results
    assert np.all(fr.decided)  # the main job's records are decided by the fast pass
    for i, c in enumerate(arb):
        assert certify.STATUS_NAMES[fr.status[i]] == c.status, (i, fr.reason[i], c.reason)
        if c.pose_lower is not None:
            # both enclose the same zero: the boxes meet
            assert np.all(fr.pose_lower[i] <= c.pose_upper) and np.all(
                c.pose_lower <= fr.pose_upper[i]
            )
            assert np.all(fr.rotation_lower[i] <= c.rotation_upper)
            assert np.all(c.rotation_lower <= fr.rotation_upper[i])
        np.testing.assert_array_equal(fr.taut_end[i], c.taut_end)
    assert np.max(fr.pose_upper - fr.pose_lower) < 1e-11  # tight enough for the tolerance


def test_fast_enclosures_hold_50_digit_roots(real, real_results):
    """An independent 50-digit root (mpmath, rotation-vector parametrisation) lies in the fast
    pass's end enclosure: six real records and a synthetic one with a slack cable."""
    fr, _ = real_results
    picks = list(range(0, len(real), len(real) // 6))[:6]
    cases = [(real.record(i), fr, i) for i in picks]
    rec, _ = cogiro_record(np.random.default_rng(6), event="slack->taut", slack_cable=6)
    slack = dataclasses.replace(rec, dt=rec.dt / 50)  # before the cable's event: still slack
    slack, _ = make_record(
        Robot(rec.exit_points, rec.platform_points, rec.stiffness, rec.mass),
        rec.position_start, rec.rotation_start, rec.l0_start, rec.velocity_start, rec.order,
        rec.taut_start, dt=slack.dt,
    )  # fmt: skip
    assert not slack.taut_start[6] and not slack.taut_end[6]
    fs = certify.fast_pass(certify.RecordBatch.from_records([slack]))
    cases.append((slack, fs, 0))
    for rec, res, k in cases:
        assert certify.STATUS_NAMES[res.status[k]] == "certified", res.reason[k]
        p, r = reference_pose(rec, rec.dt, rec.taut_end, rec.position_end, rec.rotation_end)
        assert _fast_box_has(res, k, p, r), "50-digit root outside the fast enclosure"


def test_fast_gap_is_the_distance_to_the_enclosure(real):
    """A shifted end pose: the fast pass's gap brackets the shift (refuted past tolerance,
    certified well inside it)."""
    recs = [real.record(i) for i in range(4)]
    shifted = [
        dataclasses.replace(r, position_end=r.position_end + np.array([0.0, d, 0.0]))
        for r, d in zip(recs, (3e-8, 5e-10, 2e-9, 1e-12), strict=True)
    ]
    fast, decided, _, fr = _fast(shifted)
    assert fast == ["refuted", "certified", "refuted", "certified"]
    assert 2.9e-8 < fr.gap[0] < 3.1e-8 and 1.9e-9 < fr.gap[2] < 2.1e-9


# -- batches ------------------------------------------------------------------------------
def test_record_batch_round_trips(real, tmp_path):
    rec0 = real.record(3)
    batch = certify.RecordBatch.from_records([rec0, real.record(5)])
    back = batch.record(0)
    for f in dataclasses.fields(certify.StepRecord):
        a, b = getattr(rec0, f.name), getattr(back, f.name)
        assert (a is None and b is None) or np.array_equal(a, b), f.name
    batch.save(tmp_path / "b.npz")
    loaded = certify.RecordBatch.load(tmp_path / "b.npz")
    assert len(loaded) == 2 and np.array_equal(loaded.l0_start, batch.l0_start)
    jrec = cogiro_jump_record(np.random.default_rng(0))[0]
    mixed = certify.RecordBatch.from_records([cogiro_record(np.random.default_rng(0))[0], jrec])
    assert mixed.has_jump.tolist() == [False, True]
    assert mixed.record(1).has_jump and not mixed.record(0).has_jump
    parts = list(real.chunks(20))
    assert [len(p) for p in parts] == [20, 20, len(real) - 40]
    assert np.array_equal(certify.RecordBatch.concat(parts).l0_start, real.l0_start)
    # balanced: as few chunks, of sizes that differ by at most one, the same records in order
    even = list(real.chunks(20, balanced=True))
    sizes = [len(p) for p in even]
    assert len(even) == len(parts) and max(sizes) - min(sizes) <= 1 and max(sizes) <= 20
    assert np.array_equal(certify.RecordBatch.concat(even).l0_start, real.l0_start)
    assert [len(p) for p in real.take(slice(0, 0)).chunks(20, balanced=True)] == []
    # tasks for workers: at least one per worker, at most `size` records each
    assert [len(p) for p in real.tasks(len(real), 3)] == [len(real) // 3 + (i < len(real) % 3)
                                                          for i in range(3)]  # fmt: skip
    assert max(len(p) for p in real.tasks(20, 1)) <= 20 and len(real.tasks(20, 1)) == len(parts)
    assert real.take(slice(0, 0)).tasks(20, 2) == []


def test_record_batch_refuses_mixed_robots():
    a = cogiro_record(np.random.default_rng(0))[0]
    b = dataclasses.replace(a, mass=2 * a.mass)
    with pytest.raises(ValueError, match="mass"):
        certify.RecordBatch.from_records([a, b])


def test_certify_batch_counts_and_independence(real, faults):
    recs = [real.record(i) for i in range(10)] + [faults["skipped event"]]
    recs += [faults["position off 1e-6 m"]]
    batch = certify.RecordBatch.from_records(recs[:10])
    whole = certify.certify_batch(batch)
    chunked = certify.certify_batch(batch, chunk_size=3, n_jobs=2)  # loky workers
    assert np.array_equal(whole.status, chunked.status)
    assert np.array_equal(whole.pose_lower, chunked.pose_lower)
    assert whole.counts() == {"certified": 10, "refuted": 0, "undecided": 0}
    assert set(whole.method.tolist()) == {certify.METHOD_NAMES.index("fast")}
    # flag kinds and samples count every record once per kind / sample
    by_flag = whole.counts_by_flag()
    for bit, name in certify.FLAG_NAMES.items():
        assert sum(by_flag[name].values()) == int(np.sum((batch.flags & bit) != 0))
    by_sample = whole.counts_by_sample()
    assert by_sample["certified"].sum() == 10
    assert set(by_sample["sample_id"].tolist()) == set(batch.sample_id.tolist())
    n_cpu = certify._batch.cpu_count()
    assert certify.certify_batch(batch, n_jobs=10 * n_cpu).counts() == whole.counts()


def test_certify_batch_hands_the_rest_to_arb(faults):
    """What the fast pass leaves (here a period longer than the actuator time constant, out
    of its series enclosure of exp) goes to verify_step (method 'arb')."""
    a = faults["position off 1e-6 m"]
    ev = dataclasses.replace(a, time_constant=np.full(8, 0.5 * a.dt))
    res = certify.certify_batch(certify.RecordBatch.from_records([ev]))
    assert res.method[0] == certify.METHOD_NAMES.index("arb")
    assert certify.STATUS_NAMES[res.status[0]] == "refuted", res.reason[0]
    assert "time constant" in res.fast_reason[0]
    off = certify.certify_batch(certify.RecordBatch.from_records([ev]), arb=False)
    assert certify.STATUS_NAMES[off.status[0]] == "undecided"
    cols = res.columns()
    assert cols["status"][0] == "refuted" and cols["method"][0] == "arb"
    assert res.time_s[0] > 0


@pytest.mark.slow
def test_passes_agree_on_1000_real_records():
    """1,000 records drawn from a run of the main job's study (JAX; a few minutes): every
    record the fast pass decides gets the same status from verify_step."""
    from make_records import real_records

    batch = real_records(1000)
    fr = certify.fast_pass(batch)
    recs = [batch.record(i) for i in range(len(batch))]
    arb = certify.verify_steps(recs, n_jobs=2, kantorovich=False)
    fast = [certify.STATUS_NAMES[s] for s in fr.status]
    mismatch = [i for i in range(len(batch)) if fr.decided[i] and fast[i] != arb[i].status]
    assert not mismatch, [(i, fr.reason[i], arb[i].reason) for i in mismatch[:5]]
    assert np.mean(fr.decided) > 0.95, "the fast pass should decide the main job's steps"
    print(
        f"fast pass decided {int(fr.decided.sum())} of {len(batch)}; statuses",
        {s: fast.count(s) for s in certify.STATUS_NAMES},
        "arb",
        {s: [c.status for c in arb].count(s) for s in certify.STATUS_NAMES},
    )
