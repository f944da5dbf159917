"""The closed-form first-order actuator model of a record, in float, ball and mp arithmetic.

Inside a period, with s = t - t0 (s), per cable (m,):

    V(s)  = Vc + (V0 - Vc) exp(-s / U)                               m/s
    l0(s) = l0_start + Vc s + (V0 - Vc) U (1 - exp(-s / U))           m

The ball enclosure of l0 over a time ball S uses the mean-value form
l0(S) in l0(s_m) + V(S) (S - s_m), s_m the centre of S: V has s once, so V(S) is tight, and the
overestimation is second order in the width of S.
"""

from __future__ import annotations

import mpmath
from flint import arb

from ._record import StepRecord


def velocity_ball(rec: StepRecord, s: arb) -> list[arb]:
    """V (m,) m/s enclosing V(s) for every s in the ball s (s)."""
    out = []
    for vc, v0, u in zip(rec.order, rec.velocity_start, rec.time_constant, strict=True):
        out.append(arb(float(vc)) + (arb(float(v0)) - arb(float(vc))) * (-s / arb(float(u))).exp())
    return out


def _l0_point_ball(rec: StepRecord, s: arb) -> list[arb]:
    out = []
    for l0, vc, v0, u in zip(
        rec.l0_start, rec.order, rec.velocity_start, rec.time_constant, strict=True
    ):
        ua = arb(float(u))
        decay = -((-s / ua).expm1())
        out.append(
            arb(float(l0)) + arb(float(vc)) * s + (arb(float(v0)) - arb(float(vc))) * ua * decay
        )
    return out


def l0_ball(rec: StepRecord, s: arb) -> list[arb]:
    """l0 (m,) m enclosing l0(s) for every s in the ball s (s)."""
    if s.rad() == 0:
        return _l0_point_ball(rec, s)
    sm = s.mid()
    base = _l0_point_ball(rec, sm)
    vel = velocity_ball(rec, s)
    return [b + v * (s - sm) for b, v in zip(base, vel, strict=True)]


def l0_mp(rec: StepRecord, s) -> list:
    """l0 (m,) m at the time s (s) in mpmath at the current mp precision."""
    s = mpmath.mpf(s)
    out = []
    for l0, vc, v0, u in zip(
        rec.l0_start, rec.order, rec.velocity_start, rec.time_constant, strict=True
    ):
        u = mpmath.mpf(float(u))
        vc = mpmath.mpf(float(vc))
        out.append(
            mpmath.mpf(float(l0))
            + vc * s
            + (mpmath.mpf(float(v0)) - vc) * u * (-mpmath.expm1(-s / u))
        )
    return out
