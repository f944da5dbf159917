"""Rest-length paths: l0 as a function of one parameter, in float, ball and mp arithmetic.

The verification follows an equilibrium branch of F(z, l0(u)) = 0 along a parameter u:

- `TimePath`: u = s = t - t0 in [0, dt], l0(s) the closed-form actuator law of the period
  (`_actuator`);
- `JumpPath`: u = lam in [0, 1], l0(lam) = l0_before + lam (l0_start - l0_before), the straight
  path from the rest lengths just before a jump to those just after it. The model defines the
  equilibrium after the jump as the one reached by continuation along this path.

Both offer the same four methods, so that Krawczyk pieces, event search and multiprecision
refinement are one machinery for both.
"""

from __future__ import annotations

import mpmath
import numpy as np
from flint import arb

from ._actuator import l0_ball, l0_mp, velocity_ball
from ._record import StepRecord


class TimePath:
    """l0(s) (m,) m over the period, s in [0, dt] (s)."""

    kind = "time"

    def __init__(self, record: StepRecord):
        self.record = record
        self.end = record.dt

    def ball(self, s: arb) -> list[arb]:
        return l0_ball(self.record, s)

    def velocity_ball(self, s: arb) -> list[arb]:
        return velocity_ball(self.record, s)

    def float(self, s: float) -> np.ndarray:
        return self.record.l0_at(s)

    def mp(self, s) -> list:
        return l0_mp(self.record, s)


class JumpPath:
    """l0(lam) = l0_before + lam (l0_start - l0_before) (m,) m, lam in [0, 1] (no unit)."""

    kind = "jump"

    def __init__(self, record: StepRecord):
        if not record.has_jump:
            raise ValueError("JumpPath: the record has no jump fields (l0_before, ...)")
        self.record = record
        self.end = 1.0
        self._before = np.asarray(record.l0_before, dtype=float)
        self._after = np.asarray(record.l0_start, dtype=float)

    def ball(self, lam: arb) -> list[arb]:
        out = []
        for b, a in zip(self._before, self._after, strict=True):
            lo = arb(float(b))
            out.append(lo + lam * (arb(float(a)) - lo))
        return out

    def velocity_ball(self, lam: arb) -> list[arb]:
        return [
            arb(float(a)) - arb(float(b)) for b, a in zip(self._before, self._after, strict=True)
        ]

    def float(self, lam: float) -> np.ndarray:
        if lam == 1.0:
            return self._after.copy()
        return self._before + lam * (self._after - self._before)

    def mp(self, lam) -> list:
        lam = mpmath.mpf(lam)
        return [
            mpmath.mpf(float(b)) + lam * (mpmath.mpf(float(a)) - mpmath.mpf(float(b)))
            for b, a in zip(self._before, self._after, strict=True)
        ]
