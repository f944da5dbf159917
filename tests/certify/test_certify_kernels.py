"""Ball-arithmetic kernels: Krawczyk soundness guards, mp Newton cross-check, l0 enclosure."""

from __future__ import annotations

import mpmath
import numpy as np
import pytest
from flint import arb

from certify._actuator import l0_ball, l0_mp
from certify._float_fk import cogiro_record
from certify._intervals import ball, precision
from certify._krawczyk import krawczyk_operator, krawczyk_test, preconditioner, verify_root
from certify._mpnewton import float_newton, mp_newton, mp_refine, mp_to_arb
from certify._system import System


@pytest.fixture(scope="module")
def setup():
    rec = cogiro_record(np.random.default_rng(2))[0]
    sysm = System(rec, range(8))
    z = float_newton(sysm, rec.l0_at(rec.dt), sysm.start_point())
    return rec, sysm, z


def test_box_excluding_point_refused(setup):
    """Regression: a Krawczyk box that excludes x~ must never be used for a proof."""
    rec, sysm, z = setup
    with precision(128):
        center = [arb(float(x)) for x in z]
        shifted = [arb(float(x) + 1e-6, 1e-7) for x in z]  # a box beside the point
        precond = preconditioner(sysm, z, rec.l0_at(rec.dt))
        l0 = l0_ball(rec, arb(rec.dt))
        with pytest.raises(ValueError, match="excludes"):
            krawczyk_test(sysm, center, shifted, l0, precond)
        with pytest.raises(ValueError, match="contain"):
            krawczyk_operator(sysm, center, [arb(1e-6, 1e-7)] * sysm.n, l0, precond)


def test_inflated_box_keeps_point(setup):
    """The epsilon-inflated box always contains the (poor) point it is centred on."""
    rec, sysm, z = setup
    with precision(128):
        poor = z + 1e-7  # not a root: the correction -R F is far from 0
        center = [arb(float(x)) for x in poor]
        res = verify_root(sysm, center, poor, l0_ball(rec, arb(rec.dt)), rec.l0_at(rec.dt))
        assert res.success
        assert all(b.contains(c) for b, c in zip(res.box, center, strict=True))
        assert all(b.contains(e) for b, e in zip(res.box, res.enclosure, strict=True))
        zm = mp_refine(sysm, rec.dt, z, 40)
        assert all(e.contains(mp_to_arb(x)) for e, x in zip(res.enclosure, zm, strict=True))


def test_mp_refine_matches_full_mp_newton(setup):
    rec, sysm, z = setup
    a = mp_refine(sysm, rec.dt, z, 45)
    b = mp_newton(sysm, rec.dt, z, 50)
    with mpmath.workdps(50):
        assert max(abs(x - y) for x, y in zip(a, b, strict=True)) < mpmath.mpf(10) ** -40


def test_l0_enclosure_contains_samples(setup):
    rec = setup[0]
    with precision(128):
        enc = l0_ball(rec, ball(0.0, rec.dt))
        for s in np.linspace(0, rec.dt, 7):
            with mpmath.workdps(40):
                vals = l0_mp(rec, mpmath.mpf(float(s)))
                for e, v in zip(enc, vals, strict=True):
                    assert e.contains(mp_to_arb(v))


def test_mp_to_arb_exact():
    with mpmath.workdps(60):
        for x in (mpmath.mpf(-1) / 3, mpmath.mpf(0), mpmath.mpf(2) ** -300, mpmath.pi):
            with precision(300):
                y = mp_to_arb(x)
                assert y.rad() == 0 and y.mid() == mp_to_arb(x).mid()
                assert abs(float(y) - float(x)) == 0
