"""The fast pass's float64 interval kernels against exact rational arithmetic and `_system`."""

from __future__ import annotations

from fractions import Fraction

import mpmath
import numpy as np
import pytest

from certify._fastiv import ETA, Iv, dn, matmul_enclose, matmul_upper, point_times, up
from certify._fastpaths import TimePathV, _series_terms, expm1_neg, expm1_neg_bounds
from certify._fastsys import jacobian, make_consts, pose_point, psi, residual
from certify._float_fk import cogiro_record
from certify._system import System


def _awkward(rng, n):
    """Floats of every scale: tiny, subnormal, huge, exact zeros, both signs."""
    mags = 10.0 ** rng.uniform(-320, 300, n)
    x = np.where(rng.random(n) < 0.5, -mags, mags)
    x[rng.random(n) < 0.05] = 0.0
    x[rng.random(n) < 0.05] = 5e-324
    return x


def _fr(x):
    return Fraction(float(x))


def test_up_dn_bound_every_real_that_rounds_there():
    rng = np.random.default_rng(0)
    a, b = _awkward(rng, 4000), _awkward(rng, 4000)
    with np.errstate(all="ignore"):
        for op, fop in [
            (np.add, lambda x, y: x + y),
            (np.subtract, lambda x, y: x - y),
            (np.multiply, lambda x, y: x * y),
            (np.divide, lambda x, y: x / y),
        ]:
            r = op(a, b)
            lo, hi = dn(r), up(r)
            for i in range(a.size):
                if not np.isfinite(r[i]) or (op is np.divide and b[i] == 0):
                    continue
                exact = fop(_fr(a[i]), _fr(b[i]))
                assert _fr(lo[i]) <= exact <= _fr(hi[i]), (op.__name__, a[i], b[i])


def test_interval_operations_enclose_exact_results():
    rng = np.random.default_rng(1)
    n = 600
    a_lo = rng.normal(size=n) * 10.0 ** rng.integers(-8, 8, n)
    b_lo = rng.normal(size=n) * 10.0 ** rng.integers(-8, 8, n)
    a = Iv(a_lo, a_lo + np.abs(rng.normal(size=n)) * 1e-3 * np.abs(a_lo))
    b = Iv(b_lo, b_lo + np.abs(rng.normal(size=n)) * 1e-3 * np.abs(b_lo))
    pa, pb = Iv(a_lo), Iv(b_lo)  # point intervals (lo is hi): the two-product path
    with np.errstate(all="ignore"):
        results = {"+": a + b, "-": a - b, "*": a * b, "/": a / b, "sq": a.sqr(), "k*": a * 3.7}
        results.update({"p*": pa * b, "*p": a * pb, "p*p": pa * pb, "p[]*": pa[::-1][::-1] * b})
    for i in range(n):
        x0, y0 = _fr(a_lo[i]), _fr(b_lo[i])
        for t in (0.0, 0.37, 1.0):
            y = _fr(b.lo[i]) + Fraction(t) * (_fr(b.hi[i]) - _fr(b.lo[i]))
            x = _fr(a.lo[i]) + Fraction(t) * (_fr(a.hi[i]) - _fr(a.lo[i]))
            for k, v in (("p*", x0 * y), ("*p", x * y0), ("p*p", x0 * y0), ("p[]*", x0 * y)):
                assert _fr(results[k].lo[i]) <= v <= _fr(results[k].hi[i]), (k, i)
    for i in range(n):
        for t in (0.0, 0.37, 1.0):  # points of the operand intervals (exact rationals)
            x = _fr(a.lo[i]) + Fraction(t) * (_fr(a.hi[i]) - _fr(a.lo[i]))
            y = _fr(b.lo[i]) + Fraction(1 - t) * (_fr(b.hi[i]) - _fr(b.lo[i]))
            exact = {"+": x + y, "-": x - y, "*": x * y, "sq": x * x, "k*": x * _fr(3.7)}
            if y != 0 and (b.lo[i] > 0 or b.hi[i] < 0):
                exact["/"] = x / y
            for k, v in exact.items():
                r = results[k]
                assert _fr(r.lo[i]) <= v <= _fr(r.hi[i]), (k, i)


def test_matmul_bound_is_rigorous_under_cancellation():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(30, 9, 9)) * 10.0 ** rng.integers(-3, 4, (30, 9, 9))
    x = rng.normal(size=(30, 9, 1))
    x[:, 4] = -x[:, 3] * (1 + 1e-15)  # near cancellation in every row
    c, e = matmul_enclose(a, x)
    s = matmul_upper(np.abs(a), np.abs(x))
    for k in range(30):
        for i in range(9):
            exact = sum(_fr(a[k, i, j]) * _fr(x[k, j, 0]) for j in range(9))
            assert abs(exact - _fr(c[k, i, 0])) <= _fr(e[k, i, 0])
            assert abs(exact) <= _fr(s[k, i, 0])


def test_point_times_encloses_every_product():
    rng = np.random.default_rng(3)
    r = rng.normal(size=(5, 6, 6))
    lo = rng.normal(size=(5, 6, 1))
    x = Iv(lo, lo + 1e-3)
    out = point_times(r, x)
    for t in (0.0, 0.5, 1.0):
        xs = x.lo + t * (x.hi - x.lo)
        for k in range(5):
            for i in range(6):
                exact = sum(_fr(r[k, i, j]) * _fr(xs[k, j, 0]) for j in range(6))
                assert _fr(out.lo[k, i, 0]) <= exact <= _fr(out.hi[k, i, 0])


def test_expm1_series_encloses_mpmath():
    ys = np.array([0.0, 5e-324, 1e-300, 1e-9, 1e-5, 0.01, 0.2, 0.5, 1.0])
    for terms in (6, 12, 25):
        e = expm1_neg(Iv(ys), terms)
        with mpmath.workdps(60):
            for y, lo, hi in zip(ys, e.lo, e.hi, strict=True):
                exact = -mpmath.expm1(-mpmath.mpf(float(y)))
                assert mpmath.mpf(lo) <= exact <= mpmath.mpf(hi), (terms, y)
    # the Horner form used by the time path, with its a-priori bound
    for ymax in (1e-9, 1e-3, 0.01, 0.3, 1.0):
        k = _series_terms(ymax)
        y = np.concatenate([np.linspace(0.0, ymax, 40), [5e-324, 1e-310, 1e-200]])
        e = expm1_neg_bounds(y, y, k)
        with mpmath.workdps(60):
            for yi, lo, hi in zip(y, e.lo, e.hi, strict=True):
                exact = -mpmath.expm1(-mpmath.mpf(float(yi)))
                assert mpmath.mpf(lo) <= exact <= mpmath.mpf(hi), (ymax, yi)
        typical = y[1:40]
        assert np.max((e.hi - e.lo)[1:40] / typical) < 1e-13  # tight


def test_actuator_enclosure_contains_mp_values():
    rec = cogiro_record(np.random.default_rng(4))[0]
    path = TimePathV(
        rec.l0_start[None], rec.velocity_start[None], rec.order[None], rec.time_constant[None],
        np.array([rec.dt]),
    )  # fmt: skip
    over = path.over(np.array([0.2 * rec.dt]), np.array([0.9 * rec.dt]))
    with mpmath.workdps(50):
        for s in np.linspace(0.2 * rec.dt, 0.9 * rec.dt, 5):
            point = path.at(np.array([s]))
            for k in range(rec.n_cables):
                u = mpmath.mpf(float(rec.time_constant[k]))
                vc, v0 = mpmath.mpf(float(rec.order[k])), mpmath.mpf(float(rec.velocity_start[k]))
                sm = mpmath.mpf(float(s))
                exact = (
                    mpmath.mpf(float(rec.l0_start[k]))
                    + vc * sm
                    + (v0 - vc) * u * (-mpmath.expm1(-sm / u))
                )
                assert mpmath.mpf(over.lo[0, k]) <= exact <= mpmath.mpf(over.hi[0, k])
                assert mpmath.mpf(point.lo[0, k]) <= exact <= mpmath.mpf(point.hi[0, k])


@pytest.fixture(scope="module")
def batch_system():
    recs = [cogiro_record(np.random.default_rng(i))[0] for i in range(3)]
    r0 = recs[0]
    cons = make_consts(
        r0.exit_points, r0.platform_points, r0.centre_of_mass, r0.mass, r0.gravity,
        np.stack([r.stiffness for r in recs]), np.stack([r.rotation_start for r in recs]),
    )  # fmt: skip
    taut = np.ones((3, 8), dtype=bool)
    taut[1, 3] = False
    taut[2, [0, 5]] = False
    z = pose_point(
        cons, np.stack([r.position_start for r in recs]),
        np.stack([r.rotation_start for r in recs]), taut,
    )  # fmt: skip
    z[:, 3:6] += 1e-3 * np.random.default_rng(9).normal(size=(3, 3))  # away from g = 0
    l0 = np.stack([r.l0_start for r in recs])
    return recs, cons, taut, z, l0


def test_batched_system_matches_single_record_system(batch_system):
    """Same equations, Jacobian and event functions as `_system.System` (slack rows: rho_k)."""
    recs, cons, taut, z, l0 = batch_system
    f_all, j_all, p_all = residual(cons, z, l0, taut), jacobian(cons, z, l0, taut), psi(cons, z, l0)
    for i, rec in enumerate(recs):
        tl = [k for k in range(8) if taut[i, k]]
        sysm = System(rec, tl)
        np.testing.assert_allclose(sysm.rotation_base_float(), cons.r0_f[i], atol=1e-15)
        zi = np.concatenate([z[i, :6], z[i, 6:][tl]])
        f, jac = sysm.float_residual_jacobian(zi, l0[i])
        keep = list(range(6)) + [6 + k for k in tl]
        np.testing.assert_allclose(f_all[i][keep], f, atol=1e-11, err_msg="residual")
        np.testing.assert_allclose(j_all[i][np.ix_(keep, keep)], jac, atol=1e-10, err_msg="J")
        slack = [6 + k for k in range(8) if not taut[i, k]]
        np.testing.assert_array_equal(f_all[i][slack], z[i][slack])  # the dummy rows
        for k in range(8):
            ps = sysm.psi(list(z[i]), list(l0[i]), k, "float")
            assert p_all[i, k] == pytest.approx(ps, abs=1e-12)


def test_interval_jacobian_encloses_sampled_jacobians(batch_system):
    _, cons, taut, z, l0 = batch_system
    width = np.concatenate([np.full(3, 1e-4), np.full(3, 1e-4), np.full(8, 1e-4)])
    box = Iv(z - width, z + width)
    l0_box = Iv(l0 - 1e-6, l0 + 1e-6)
    f_iv, j_iv = residual(cons, box, l0_box, taut), jacobian(cons, box, l0_box, taut)
    rng = np.random.default_rng(5)
    for _ in range(20):
        zs = z + width * rng.uniform(-1, 1, z.shape)
        ls = l0 + 1e-6 * rng.uniform(-1, 1, l0.shape)
        js, fs = jacobian(cons, zs, ls, taut), residual(cons, zs, ls, taut)
        assert np.all((j_iv.lo <= js) & (js <= j_iv.hi))
        assert np.all((f_iv.lo <= fs) & (fs <= f_iv.hi))
    assert np.all(j_iv.hi - j_iv.lo >= 0) and ETA > 0


def test_eye_minus_point_times_encloses_every_matrix():
    from certify._fastiv import eye_minus_point_times

    rng = np.random.default_rng(7)
    r = rng.normal(size=(3, 5, 5)) * 10.0 ** rng.integers(-2, 3, (3, 5, 5))
    lo = rng.normal(size=(3, 5, 5))
    x = Iv(lo, lo + np.abs(rng.normal(size=(3, 5, 5))) * 1e-6)
    cm, cr = eye_minus_point_times(r, x)
    for t in (0.0, 0.3, 1.0):
        xs = x.lo + t * (x.hi - x.lo)
        for k in range(3):
            for i in range(5):
                for j in range(5):
                    exact = Fraction(int(i == j)) - sum(
                        _fr(r[k, i, q]) * _fr(xs[k, q, j]) for q in range(5)
                    )
                    assert abs(exact - _fr(cm[k, i, j])) <= _fr(cr[k, i, j])
