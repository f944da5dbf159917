"""The jump proven by strong monotonicity (`certify._fastmono`): the energy's gradient and
Hessian, their enclosures, the proof on the main job's real jumps, a 50-digit root inside
its end box, and wrong records never certified through it."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import pytest
from _mpref import inside_box, reference_pose

import certify
from certify import _fastmono as fm
from certify._fastiv import Iv
from certify._fastpaths import JumpPathV
from certify._fastsys import (
    _cayley_parts,
    cayley_apply,
    make_consts,
    pose_point,
    residual,
    rotation,
    sqnorm3,
)

MAIN_JOB = pathlib.Path(__file__).resolve().parents[1] / "data" / "certify_case2_main_job.npz"


@pytest.fixture(scope="module")
def batch():
    return certify.RecordBatch.load(MAIN_JOB)


def _setup(b):
    cons = make_consts(
        b.exit_points, b.platform_points, b.centre_of_mass, b.mass, b.gravity,
        b.stiffness, b.rotation_start,
    )  # fmt: skip
    path = JumpPathV(b.l0_before, b.l0_start)
    x_before = pose_point(cons, b.position_before, b.rotation_before, b.taut_before)[:, :6]
    return cons, path, x_before


def _energy(cons, x, l0):
    """V = sum K / 2 max(rho - l0, 0)^2 + W (p_z + (C(g) c0)_z), in float, independently."""
    p, g = x[:, :3], x[:, 3:6]
    gg, f = _cayley_parts(g)
    rb, _ = cayley_apply(g[:, None, :], cons.b0_f, gg[:, None], f[:, None])
    rc, _ = cayley_apply(g, cons.c0_f, gg, f)
    rho = np.sqrt(sqnorm3(cons.a[None] - p[:, None, :] - rb))
    elastic = 0.5 * np.sum(cons.k * np.maximum(rho - l0, 0.0) ** 2, axis=1)
    return elastic + cons.weight_f * (p[:, 2] + rc[:, 2])


def _poses(b, cons, scale=1e-3, seed=0):
    """Poses off the equilibria before the jumps (some cables slack, some taut, g != 0)."""
    x = pose_point(cons, b.position_before, b.rotation_before, b.taut_before)[:, :6]
    return x + np.random.default_rng(seed).normal(size=x.shape) * scale


def test_gradient_and_hessian_are_those_of_the_energy(batch):
    cons, _, _ = _setup(batch)
    x, l0 = _poses(batch, cons), batch.l0_before
    q = fm.terms(cons, x, l0)
    assert np.any(q.s < 0) and np.any(q.s > 0)  # both kinds of cable
    g = fm.gradient(q)
    h = fm.hessian(q, fm.elastic(q, cons.k, lower=False))
    eps = 1e-7
    eye = np.eye(6)
    g_fd = np.stack(
        [(_energy(cons, x + eps * eye[i], l0) - _energy(cons, x - eps * eye[i], l0)) / (2 * eps)
         for i in range(6)], axis=1,
    )  # fmt: skip
    assert np.max(np.abs(g - g_fd)) < 1e-6 * np.max(np.abs(g))
    h_fd = np.stack(
        [(fm.gradient(fm.terms(cons, x + eps * eye[i], l0))
          - fm.gradient(fm.terms(cons, x - eps * eye[i], l0))) / (2 * eps)
         for i in range(6)], axis=2,
    )  # fmt: skip
    assert np.max(np.abs(h - h_fd)) < 1e-6 * np.max(np.abs(h))
    assert np.max(np.abs(h - h.swapaxes(1, 2))) < 1e-12 * np.max(np.abs(h))


def test_gradient_vanishes_with_the_wrench(batch):
    """G = -(force, T^T moment) of the equilibrium system (`_fastsys.residual`), with
    T = 2 / (1 + g.g) (I + [g]x) the chart's angular velocity per dg (invertible): zero
    exactly where the wrench is, as at the float equilibria after the jumps."""
    cons, _, _ = _setup(batch)
    x = _poses(batch, cons)
    q = fm.terms(cons, x, batch.l0_before)
    taut = q.s > 0
    z = np.concatenate([x, np.where(taut, q.rho, 0.0)], 1)
    wrench = residual(cons, z, batch.l0_before, taut)[:, 0:6]
    g = fm.gradient(q)
    gv = x[:, 3:6]
    skew = np.zeros((len(gv), 3, 3))
    skew[:, [2, 0, 1], [1, 2, 0]] = gv
    skew[:, [1, 2, 0], [2, 0, 1]] = -gv
    t = (2.0 / (1.0 + np.sum(gv * gv, axis=1)))[:, None, None] * (np.eye(3) + skew)
    scale = np.max(np.abs(wrench))
    np.testing.assert_allclose(g[:, 0:3], -wrench[:, 0:3], rtol=0, atol=1e-12 * scale)
    moment = np.einsum("nji,nj->ni", t, wrench[:, 3:6])
    np.testing.assert_allclose(g[:, 3:6], -moment, rtol=0, atol=1e-12 * scale)
    x1 = pose_point(cons, batch.position_start, batch.rotation_start, batch.taut_start)[:, :6]
    g1 = fm.gradient(fm.terms(cons, x1, batch.l0_start))
    assert np.max(np.abs(g1)) < 1e-6  # N: the engine's own tolerance
    assert np.max(np.abs(fm.gradient(fm.terms(cons, x, batch.l0_before)))) > 1e-2


def test_enclosures_hold_the_point_values(batch):
    """Over small boxes, the interval gradient, Hessian (elastic terms over [0, K] where a
    cable's sign is open) and chord derivative hold their float values at points inside;
    the lower matrix Q lies below H (H - Q positive semidefinite)."""
    cons, _, _ = _setup(batch)
    x, l0 = _poses(batch, cons, scale=2e-4, seed=1), batch.l0_before
    rad = 3e-5
    box = Iv(x - rad, x + rad)
    qi = fm.terms(cons, box, Iv(l0))
    gi, hi = fm.gradient(qi), fm.hessian(qi, fm.elastic(qi, cons.k, lower=False))
    qi_low = fm.hessian(qi, fm.elastic(qi, cons.k, lower=True))
    v = np.random.default_rng(2).normal(size=x.shape) * 1e-3
    l0dot = np.random.default_rng(3).normal(size=l0.shape) * 1e-4
    di = fm.chord_derivative(qi, cons.k, v, Iv(l0dot))
    rng = np.random.default_rng(4)
    for _ in range(5):
        xp = x + rng.uniform(-rad, rad, size=x.shape)
        q = fm.terms(cons, xp, l0)
        g, h = fm.gradient(q), fm.hessian(q, fm.elastic(q, cons.k, lower=False))
        assert np.all((gi.lo <= g) & (g <= gi.hi))
        assert np.all((hi.lo <= h) & (h <= hi.hi))
        eps = 1e-6
        d_fd = (
            fm.gradient(fm.terms(cons, xp + eps * v, l0 + eps * l0dot))
            - fm.gradient(fm.terms(cons, xp - eps * v, l0 - eps * l0dot))
        ) / (2 * eps)
        tol = 1e-5 * np.max(np.abs(d_fd))
        assert np.all((di.lo - tol <= d_fd) & (d_fd <= di.hi + tol))
    # H - Q: the elastic terms of the cables not proven taut, positive semidefinite
    low_mid = 0.5 * (qi_low.lo + qi_low.hi)
    full_mid = 0.5 * (hi.lo + hi.hi)
    assert np.min(np.linalg.eigvalsh(full_mid - low_mid)) > -1e-6 * np.max(np.abs(full_mid))


def test_real_jumps_proven_by_monotonicity(batch):
    """The main job's 48 real jumps (each with a configuration change on the way): proven,
    the proven configuration at lam = 1 is the engine's, and the engine's pose after the
    jump lies in the end box (1e-12 wide or so)."""
    cons, path, x_before = _setup(batch)
    res = fm.prove_jumps(cons, path, x_before, batch.taut_before)
    assert np.all(res.ok), list(res.why[~res.ok])
    np.testing.assert_array_equal(res.taut_end, batch.taut_start)
    assert np.any(batch.taut_before != batch.taut_start, axis=1).all()
    x_start = pose_point(cons, batch.position_start, batch.rotation_start, batch.taut_start)
    gap = np.maximum(res.end.lo - x_start[:, :6], x_start[:, :6] - res.end.hi)
    assert np.max(gap) < 1e-11  # the float pose is within round-off of the box
    assert np.max(res.end.hi - res.end.lo) < 1e-10
    assert np.all(res.pieces >= 3)  # a piece around each configuration change
    # in blocks of records (memory): the same result for any block size, and none at all
    small = fm.BLOCK
    try:
        fm.BLOCK = 5
        again = fm.prove_jumps(cons, path, x_before, batch.taut_before)
    finally:
        fm.BLOCK = small
    np.testing.assert_array_equal(again.end.lo, res.end.lo)
    np.testing.assert_array_equal(again.end.hi, res.end.hi)
    none = fm.prove_jumps(cons.take([]), path.take([]), x_before[:0], batch.taut_before[:0])
    assert none.ok.shape == (0,) and none.end.lo.shape == (0, 6)


def test_monotone_end_box_holds_a_50_digit_root(batch):
    """An independent 50-digit equilibrium (mpmath, rotation-vector parametrisation) after
    the jump lies in the monotone proof's end box."""
    cons, path, x_before = _setup(batch)
    res = fm.prove_jumps(cons, path, x_before, batch.taut_before)
    rot = rotation(cons, res.end[:, 3:6])
    for i in (0, 17, 40):
        rec = batch.record(i)
        p, r = reference_pose(rec, 0.0, rec.taut_start, rec.position_start, rec.rotation_start)

        class _Box:
            pose_lower, pose_upper = res.end.lo[i], res.end.hi[i]
            rotation_lower, rotation_upper = rot.lo[i], rot.hi[i]

        assert inside_box(_Box, p, r), i


def _cover_off():
    """Fast-pass options under which the event-locating cover cannot cross a configuration
    change, so every such jump goes to the monotone proof."""
    return {"max_events": 0, "retry_contraction": None}


def test_fast_pass_certifies_through_the_monotone_proof(batch):
    fr = certify.fast_pass(batch, **_cover_off())
    assert np.all(fr.status == 0) and np.all(fr.jump_monotone), list(fr.reason)
    assert all(e == () for e in fr.jump_events)
    assert np.max(fr.jump_gap) < 1e-11 and np.max(fr.gap_upper) < 1e-12
    off = certify.fast_pass(batch, monotone_jumps=False, **_cover_off())
    assert not off.decided.any()  # the cover alone hands them all on
    res = certify.certify_batch(batch.take([0, 1]), fast_options=_cover_off(), arb=False)
    assert list(res.jump_proof) == ["monotonicity", "monotonicity"]
    assert list(certify.certify_batch(batch.take([2]), arb=False).jump_proof) == ["events"]
    # the same end enclosures as with the events located, to their widths
    ev = certify.fast_pass(batch)
    assert np.all(fr.pose_lower <= ev.pose_upper) and np.all(ev.pose_lower <= fr.pose_upper)


def test_wrong_jumps_never_certified_through_the_monotone_proof(batch):
    """Fault-injected jumps, the cover off: the pose after the jump off by 1e-6 m, a cable of
    the configuration after it flipped, the pose before it moved by 1 mm (then the proof
    does not start: the float pose is not in its first box), and a jump onto a far pose."""
    recs = [batch.record(i) for i in range(4)]
    moved = dataclasses.replace(recs[0], position_start=recs[0].position_start + [0, 0, 1e-6])
    taut = recs[1].taut_start.copy()
    taut[np.flatnonzero(taut)[0]] = False
    flipped = dataclasses.replace(recs[1], taut_start=taut, taut_end=taut)
    before = dataclasses.replace(recs[2], position_before=recs[2].position_before + [1e-3, 0, 0])
    far = dataclasses.replace(recs[3], position_start=recs[3].position_start + [0, 0, 5e-3])
    fr = certify.fast_pass(certify.RecordBatch.from_records([moved, flipped, before, far]),
                           **_cover_off())  # fmt: skip
    names = [certify.STATUS_NAMES[s] for s in fr.status]
    assert names[0] == "refuted" and "off the continuation" in fr.reason[0]
    assert 0.9e-6 < fr.jump_gap[0] < 1.1e-6
    assert names[1] == "refuted" and "after the jump" in fr.reason[1]
    assert names[2] == "undecided" and not fr.decided[2] and not fr.jump_monotone[2]
    assert names[3] == "refuted" and "off the continuation" in fr.reason[3]
    assert fr.jump_gap[3] > 4e-3


def test_what_the_first_try_leaves_is_tried_with_finer_pieces(batch):
    """A first try with one piece per jump and no split at the configuration change fails on
    these jumps (the chord across the change is too far from the branch); the second try,
    with finer pieces, proves them, with the same end as the default settings."""
    cons, path, x_before = _setup(batch)
    coarse = {"pieces": 1, "split_rounds": 0}
    alone = fm.prove_jumps(cons, path, x_before, batch.taut_before, {**coarse, "retry": None})
    assert alone.ok.sum() < len(batch) // 2
    again = fm.prove_jumps(cons, path, x_before, batch.taut_before, coarse)
    ref = fm.prove_jumps(cons, path, x_before, batch.taut_before)
    assert np.all(again.ok) and np.all(ref.ok)
    assert np.all(again.pieces[~alone.ok] > 1)
    np.testing.assert_array_equal(again.taut_end, ref.taut_end)
    assert np.all((again.end.lo <= ref.end.hi) & (ref.end.lo <= again.end.hi))


def test_a_jump_is_proven_only_if_every_piece_is(batch):
    """A record counts as proven only when all its pieces are: the per-record count, for any
    number of failing pieces (two failing pieces must not cancel; a record without pieces is
    not proven), and on the stored jumps with the piece of each configuration change left
    long enough to fail."""
    rec = np.array([0, 0, 1, 1, 1, 2, 3, 3])
    ok = np.array([False, False, True, False, True, True, True, True])
    np.testing.assert_array_equal(fm.every_piece(rec, ok, 5), [False, False, True, True, False])
    cons, path, x_before = _setup(batch)
    info: dict = {}
    opts = {"pieces": 2, "split_rounds": 0, "retry": None}
    res = fm.prove_jumps(cons, path, x_before, batch.taut_before, opts, info)
    failing = np.bincount(info["rec"], weights=~info["piece_ok"], minlength=len(batch))
    assert np.all(failing >= 1) and not np.any(res.ok)
