"""Soundness of certify.verify_step: true roots inside enclosures, wrong results refuted."""

from __future__ import annotations

import dataclasses
import json
import pathlib

import mpmath
import numpy as np
import pytest
from _mpref import inside_box, reference_pose
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import certify
from certify._float_fk import (
    COGIRO_A,
    COGIRO_B,
    Robot,
    cable_lengths,
    cogiro_record,
    make_record,
    min_norm_tensions,
    rotvec_matrix,
    solve_fk,
)

FK_CASES = pathlib.Path(__file__).resolve().parents[1] / "data" / "fk_cases.json"


@pytest.fixture(scope="module")
def plain():
    return cogiro_record(np.random.default_rng(11))[0]


@pytest.fixture(scope="module")
def plain_cert(plain):
    return certify.verify_step(plain)


def _assert_root_inside(rec, cert):
    p, r = reference_pose(rec, rec.dt, cert.taut_end, rec.position_end, rec.rotation_end)
    assert inside_box(cert, p, r), "50-digit root outside the certified enclosure"


def test_cogiro_step_certified_with_root_inside(plain, plain_cert):
    c = plain_cert
    assert c.status == certify.CERTIFIED, c.reason
    assert c.events == ()
    assert np.array_equal(c.taut_end, plain.taut_end)
    assert c.gap <= c.pose_tolerance
    # tight enclosure (mp-refined point): far below the float accuracy of the engine
    assert np.max(c.pose_upper - c.pose_lower) < 1e-14
    _assert_root_inside(plain, c)


def test_kantorovich_and_krawczyk_figures(plain_cert):
    k, w = plain_cert.kantorovich, plain_cert.krawczyk
    assert k["valid"] and k["product"] <= 1.0
    assert k["product"] == pytest.approx(2 * (6 + 8) * k["a0"] * k["b0"] * k["c"], rel=1e-9), (
        "product is 2 n A0 B0 C"
    )
    assert 0 < k["dt_used"] <= 1e-3 and k["halvings"] >= 0
    assert w["dt_used"] > 0 and w["pieces"] >= 1 and w["contraction"] < 1


def test_kantorovich_ball_contains_roots(plain):
    """The Kantorovich ball U holds the true root at every time of the valid interval."""
    from flint import arb

    from certify._actuator import l0_ball
    from certify._intervals import ball, precision
    from certify._kantorovich import kantorovich_test
    from certify._mpnewton import float_newton
    from certify._system import System

    sysm = System(plain, range(8))
    with precision(128):
        z0 = float_newton(sysm, plain.l0_at(0.0), sysm.start_point())
        res = kantorovich_test(sysm, [arb(float(x)) for x in z0], l0_ball(plain, ball(0, 1e-3)))
        assert res.valid
        for s in (0.0, 5e-4, 1e-3):
            p, _ = reference_pose(
                plain, s, plain.taut_start, plain.position_start, plain.rotation_start
            )
            for i in range(3):
                assert res.box[i].contains(arb(str(p[i])))


def test_perturbed_position_refuted_with_gap(plain):
    bad = dataclasses.replace(plain, position_end=plain.position_end + np.array([0, 3e-8, 0]))
    c = certify.verify_step(bad, kantorovich=False)
    assert c.status == certify.REFUTED
    assert 2.9e-8 < c.position_gap < 3.1e-8


def test_perturbed_rotation_refuted(plain):
    bad = dataclasses.replace(
        plain, rotation_end=rotvec_matrix(np.array([2e-8, 0, 0])) @ plain.rotation_end
    )
    c = certify.verify_step(bad, kantorovich=False)
    assert c.status == certify.REFUTED and c.rotation_gap > 1e-8


def test_tolerance_controls_verdict(plain):
    bad = dataclasses.replace(plain, position_end=plain.position_end + 1e-10)
    assert certify.verify_step(bad, kantorovich=False).status == certify.CERTIFIED
    c = certify.verify_step(bad, pose_tolerance=1e-11, kantorovich=False)
    assert c.status == certify.REFUTED


def test_wrong_configuration_refuted(plain):
    taut = plain.taut_end.copy()
    taut[3] = False
    c = certify.verify_step(dataclasses.replace(plain, taut_end=taut), kantorovich=False)
    assert c.status == certify.REFUTED and "configuration" in c.reason


@pytest.mark.parametrize("kind", ["taut->slack", "slack->taut"])
def test_event_found_with_true_time_inside(kind):
    rec, float_events = cogiro_record(np.random.default_rng(5), event=kind, slack_cable=1)
    assert [(e[0], e[2]) for e in float_events] == [(1, kind)]
    c = certify.verify_step(rec, kantorovich=False)
    assert c.status == certify.CERTIFIED, c.reason
    assert len(c.events) == 1
    ev = c.events[0]
    assert (ev.cable, ev.direction) == (1, kind)
    assert ev.t_lo <= ev.t_hi and ev.t_hi - ev.t_lo < 1e-12
    assert abs(float_events[0][1] - 0.5 * (ev.t_lo + ev.t_hi)) < 1e-9  # float bisection
    # 50-digit check: the event function changes sign across the enclosure (old configuration)
    signs = []
    for t in (ev.t_lo, ev.t_hi):
        s = mpmath.mpf(t) - rec.t0
        p, r = reference_pose(rec, s, rec.taut_start, rec.position_start, rec.rotation_start)
        with mpmath.workdps(50):
            b = r * mpmath.matrix([mpmath.mpf(float(x)) for x in rec.platform_points[1]])
            d = (
                mpmath.matrix([mpmath.mpf(float(x)) for x in rec.exit_points[1]])
                - mpmath.matrix(p)
                - b
            )
            u, vc, v0 = (
                mpmath.mpf(float(x[1])) for x in (rec.time_constant, rec.order, rec.velocity_start)
            )
            l0 = (
                mpmath.mpf(float(rec.l0_start[1]))
                + vc * s
                + (v0 - vc) * u * (1 - mpmath.exp(-s / u))
            )
            signs.append(mpmath.norm(d) - l0)
    if kind == "taut->slack":
        assert signs[0] >= 0 >= signs[1]
    else:
        assert signs[0] <= 0 <= signs[1]
    _assert_root_inside(rec, c)


def test_missed_event_refuted():
    rec, _ = cogiro_record(np.random.default_rng(5), event="taut->slack", slack_cable=1)
    robot = Robot(rec.exit_points, rec.platform_points, rec.stiffness, rec.mass)
    # a float engine that ignores the event: stays in the start configuration
    p, r = solve_fk(
        robot, rec.l0_at(rec.dt), rec.taut_start, rec.position_start, rec.rotation_start
    )
    bad = dataclasses.replace(rec, position_end=p, rotation_end=r, taut_end=rec.taut_start)
    c = certify.verify_step(bad, kantorovich=False)
    assert c.status == certify.REFUTED and "missed event" in c.reason


def test_singular_configuration_undecided():
    """All cables on one platform point: the moment equations vanish (singular Jacobian)."""
    rng = np.random.default_rng(0)
    rec = cogiro_record(rng)[0]
    sing = dataclasses.replace(rec, platform_points=np.zeros((8, 3)))
    c = certify.verify_step(sing)
    assert c.status == certify.UNDECIDED and c.reason


def test_precision_escalation(plain):
    c = certify.verify_step(plain, precision_bits=20, kantorovich=False)
    assert c.status == certify.CERTIFIED and c.precision_bits > 20
    c = certify.verify_step(plain, precision_bits=20, max_precision_bits=20, kantorovich=False)
    assert c.status == certify.UNDECIDED and "precision limit" in c.reason


def _reference_records():
    cases = json.loads(FK_CASES.read_text())["cases"]
    out = []
    for case in cases:
        m = case["m"]
        x = np.array(case["X"])
        r = rotvec_matrix(x[3:])
        base = dict(
            sample_id=0, step_index=0, t0=0.0, dt=1e-3,
            exit_points=case["A"], platform_points=case["b"], mass=case["mass"],
            centre_of_mass=case["com_platform"], gravity=case["g"], stiffness=case["K"],
            position_start=x[:3], rotation_start=r, taut_start=case["taut"],
            l0_start=case["l0"], velocity_start=np.zeros(m), order=np.zeros(m),
            time_constant=np.full(m, 0.1), position_end=x[:3], rotation_end=np.array(case["R"]),
            taut_end=case["taut"],
        )  # fmt: skip
        out.append(pytest.param(certify.StepRecord(**base), id=case["name"]))
    return out


@pytest.mark.parametrize("rec", _reference_records())
def test_reference_fk_cases(rec):
    c = certify.verify_step(rec, kantorovich=False)
    assert c.status == certify.CERTIFIED, c.reason
    assert c.gap < 1e-9  # the reference solutions agree to ~1e-12
    _assert_root_inside(rec, c)


@st.composite
def random_robots(draw):
    """CoGiRo-like suspended robots with random geometry, stiffness and mass."""
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    a = COGIRO_A + rng.normal(0, 0.3, (8, 3))
    b = COGIRO_B + rng.normal(0, 0.05, (8, 3))
    robot = Robot(a, b, rng.uniform(500, 5000, 8), float(rng.uniform(0.05, 5)))
    p = np.array([0, 0, 2.0]) + rng.uniform(-0.5, 0.5, 3)
    r = rotvec_matrix(rng.uniform(-0.05, 0.05, 3))
    tau = min_norm_tensions(robot, p, r)
    return robot, p, r, tau, rng


@settings(max_examples=10, deadline=None, suppress_health_check=list(HealthCheck))
@given(random_robots())
def test_random_robots_root_inside(case):
    robot, p, r, tau, rng = case
    assume(np.all(tau > 0.05 * np.mean(np.abs(tau))))  # a feasible all-taut pose
    l0 = cable_lengths(robot, p, r) - tau / robot.stiffness
    order = rng.uniform(-5e-3, 5e-3, tau.shape[0])
    rec, events = make_record(robot, p, r, l0, order, order)
    assume(not events)
    c = certify.verify_step(rec, kantorovich=False)
    assert c.status == certify.CERTIFIED, c.reason
    _assert_root_inside(rec, c)


def test_batch_parallel_equals_serial(plain):
    recs = [
        plain,
        cogiro_record(np.random.default_rng(3))[0],
        dataclasses.replace(plain, position_end=plain.position_end + 1e-6),
    ]
    serial = certify.verify_steps(recs, n_jobs=1, kantorovich=False)
    par = certify.verify_steps(recs, n_jobs=2, kantorovich=False)

    def strip(c):
        d = c.to_dict()
        d.pop("time_s")
        return json.dumps(d, sort_keys=True)

    assert [strip(c) for c in serial] == [strip(c) for c in par]
    assert [c.status for c in serial] == ["certified", "certified", "refuted"]


def test_to_dict_is_json(plain_cert):
    d = plain_cert.to_dict()
    json.dumps(d)
    assert d["status"] == "certified" and len(d["pose_lower"]) == 6
    assert {"kantorovich_product", "krawczyk_dt_used", "event_t_lo"} <= set(d)
