"""An independent 50-digit reference root (mpmath only, rotation-vector parametrisation)."""

from __future__ import annotations

import mpmath
import numpy as np


def _rotvec(t):
    th = mpmath.sqrt(t[0] ** 2 + t[1] ** 2 + t[2] ** 2)
    k = mpmath.matrix([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    if th == 0:
        return mpmath.eye(3)
    return mpmath.eye(3) + (mpmath.sin(th) / th) * k + ((1 - mpmath.cos(th)) / th**2) * (k * k)


def reference_pose(rec, s, taut, p0, r0, dps: int = 50):
    """(p (3,) mpf list, R 3x3 mpmath matrix): equilibrium at t0 + s near (p0, r0)."""
    with mpmath.workdps(dps):
        u = [mpmath.mpf(float(x)) for x in rec.time_constant]
        l0 = [
            mpmath.mpf(float(rec.l0_start[i]))
            + mpmath.mpf(float(rec.order[i])) * s
            + (mpmath.mpf(float(rec.velocity_start[i])) - mpmath.mpf(float(rec.order[i])))
            * u[i]
            * (1 - mpmath.exp(-mpmath.mpf(s) / u[i]))
            for i in range(rec.n_cables)
        ]
        r0m = mpmath.matrix([[mpmath.mpf(float(x)) for x in row] for row in r0])
        for _ in range(8):  # polar decomposition: the exact rotation nearest the float r0
            r0m = (r0m + mpmath.inverse(r0m).T) / 2
        a = [mpmath.matrix([mpmath.mpf(float(x)) for x in row]) for row in rec.exit_points]
        b = [mpmath.matrix([mpmath.mpf(float(x)) for x in row]) for row in rec.platform_points]
        c = mpmath.matrix([mpmath.mpf(float(x)) for x in rec.centre_of_mass])
        w = mpmath.matrix([0, 0, -mpmath.mpf(float(rec.mass)) * mpmath.mpf(float(rec.gravity))])

        def cross(x, y):
            return mpmath.matrix(
                [x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0]]
            )

        def f(*x):
            p = mpmath.matrix(x[:3])
            r = _rotvec(x[3:]) * r0m
            force, moment = w.copy(), cross(r * c, w)
            for i in range(rec.n_cables):
                if not taut[i]:
                    continue
                rb = r * b[i]
                d = a[i] - p - rb
                rho = mpmath.norm(d)
                t = mpmath.mpf(float(rec.stiffness[i])) * (rho - l0[i]) / rho
                force += t * d
                moment += t * cross(rb, d)
            return list(force) + list(moment)

        x0 = [mpmath.mpf(float(v)) for v in p0] + [mpmath.mpf(0)] * 3
        sol = mpmath.findroot(f, x0, tol=mpmath.mpf(10) ** (-2 * dps + 10))
        p = [sol[i] for i in range(3)]
        r = _rotvec([sol[3], sol[4], sol[5]]) * r0m
        return p, r


def inside_box(cert, p, r, slack: float = 0.0) -> bool:
    """The mp pose lies in the certificate's position box and rotation enclosure."""
    ok = all(
        mpmath.mpf(cert.pose_lower[i]) - slack <= p[i] <= mpmath.mpf(cert.pose_upper[i]) + slack
        for i in range(3)
    )
    lo, hi = np.asarray(cert.rotation_lower), np.asarray(cert.rotation_upper)
    for i in range(3):
        for j in range(3):
            ok = ok and mpmath.mpf(lo[i, j]) - slack <= r[i, j] <= mpmath.mpf(hi[i, j]) + slack
    return bool(ok)
