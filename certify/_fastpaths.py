"""Rest-length paths of `_paths` for a batch of records, in float64 and `Iv` enclosures.

Time path (s in [0, dt]): l0(s) = l0_start + Vc s + (V0 - Vc) U E(s / U), E(y) = 1 - exp(-y).
No library exponential is trusted: E is enclosed by its alternating Taylor series,

    E(y) = sum_{k >= 1} (-1)^(k+1) y^k / k!,   |E(y) - S_K(y)| <= y^(K+1) / (K+1)!,

valid for 0 <= y <= 1 (the terms then decrease, so the first omitted term bounds the rest);
K is chosen for the batch so that y^K / (K+1)! <= 2^-60 at the largest y, and the remainder
is bounded by 2^-58 y. S_K is evaluated by Horner's rule in float64 with the a-priori bound
|fl(S_K(y)) - S_K(y)| <= gamma_(2K+1) sum_k y^k / k! + (2K + 2) 2^-1022 <= (2K + 2) 2^-52 y
+ (2K + 2) 2^-1022 (coefficients rounded too; sum_k y^k / k! <= (e - 1) y for y <= 1);
E is increasing, so E([y_lo, y_hi]) = [E(y_lo), E(y_hi)]. Records with dt > U (y > 1) are
left to the ball-arithmetic path. Over a parameter slice [s_a, s_b] the mean-value form
l0(S) in l0(s_m) + V(S) (S - s_m) with V(S) = Vc + (V0 - Vc) (1 - E(S / U)) is used (E is
increasing, so E(S / U) = [E(s_a / U).lo, E(s_b / U).hi]), as in `_actuator`.

Jump path (lam in [0, 1]): l0(lam) = l0_before + lam (l0_start - l0_before), and exactly
l0_start at lam = 1.
"""

from __future__ import annotations

import math

import numpy as np

from ._fastiv import ETA, ULP1, Iv, dn, up, up_nonneg


def _series_terms(ymax: float) -> int:
    """K with ymax^K / (K + 1)! <= 2^-60 (at least 2)."""
    k = 2
    while k < 40:
        if ymax**k / math.factorial(k + 1) <= 2.0**-60:
            return k
        k += 1
    return k


def expm1_neg_bounds(y_lo: np.ndarray, y_hi: np.ndarray, terms: int) -> Iv:
    """Enclosure of E(y) = 1 - exp(-y) over [y_lo, y_hi], 0 <= y_lo <= y_hi <= 1, with
    y^terms / (terms + 1)! <= 2^-60 there (Horner in float64 with an a-priori error bound)."""
    coef = [(-1.0) ** (k + 1) / math.factorial(k) for k in range(1, terms + 1)]

    def horner(y):
        acc = np.full(y.shape, coef[-1])
        for c in coef[-2::-1]:
            acc = acc * y + c
        return acc * y

    slack = 2.0 * terms + 2.0
    out = []
    for y, sign in ((y_lo, -1.0), (y_hi, 1.0)):
        err = up_nonneg(up_nonneg(slack * ULP1 * y + 2.0**-58 * y) + slack * ETA)
        v = horner(y)
        out.append(up(v + err) if sign > 0 else dn(v - err))
    return Iv(np.maximum(out[0], 0.0), out[1])


def expm1_neg(y: Iv, terms: int) -> Iv:
    """Enclosure of E(y) = 1 - exp(-y) for 0 <= y <= 1 (by the alternating series)."""
    term = y
    acc = y
    for k in range(2, terms + 1):
        term = term * y / float(k)  # y^k / k!
        acc = acc - term if k % 2 == 0 else acc + term
    rest = (term * y / float(terms + 1)).hi  # y^(K+1) / (K+1)! bounds the remainder
    return Iv(dn(acc.lo - rest), up(acc.hi + rest))


class TimePathV:
    """The actuator law of each record of a batch (arrays (n_rec, m)); parameter s (s)."""

    kind = "time"

    def __init__(self, l0_start, velocity_start, order, time_constant, dt):
        self.l0 = np.asarray(l0_start, dtype=float)
        self.v0 = np.asarray(velocity_start, dtype=float)
        self.vc = np.asarray(order, dtype=float)
        self.u = np.asarray(time_constant, dtype=float)
        self.end = np.asarray(dt, dtype=float)
        ymax = float(np.max(self.end[:, None] / self.u)) if self.end.size else 0.0
        self.usable = np.all(self.end[:, None] <= self.u, axis=1)  # y <= 1
        self.terms = _series_terms(min(ymax, 1.0))

    def take(self, idx) -> TimePathV:
        out = TimePathV.__new__(TimePathV)
        out.l0, out.v0, out.vc, out.u = self.l0[idx], self.v0[idx], self.vc[idx], self.u[idx]
        out.end, out.usable, out.terms = self.end[idx], self.usable[idx], self.terms
        return out

    def float(self, s) -> np.ndarray:
        s = np.asarray(s, dtype=float)[:, None]
        return self.l0 + self.vc * s + (self.v0 - self.vc) * self.u * (-np.expm1(-s / self.u))

    def _e(self, s) -> Iv:
        """E(s / U) (n_rec, m) enclosure at float times s (n_rec,), s >= 0."""
        s = np.asarray(s, dtype=float)[:, None]
        y = s / self.u
        return expm1_neg_bounds(np.maximum(dn(y), 0.0), up(y), self.terms)

    def at(self, s) -> Iv:
        """l0 (n_rec, m) enclosure at the float times s (n_rec,)."""
        s_col = np.asarray(s, dtype=float)[:, None]
        dv = Iv(self.v0) - self.vc
        return (Iv(self.l0) + Iv(self.vc) * s_col) + (dv * self.u) * self._e(s)

    def velocity_over(self, a, b) -> Iv:
        """V = d l0 / ds (n_rec, m) m/s enclosure for every s in [a, b]."""
        ea, eb = self._e(a), self._e(b)
        decay = 1.0 - Iv(ea.lo, eb.hi)  # exp(-S / U)
        return (Iv(self.v0) - self.vc) * decay + self.vc

    def over(self, a, b) -> Iv:
        """l0 (n_rec, m) enclosure for every s in [a, b] (float arrays (n_rec,))."""
        a = np.asarray(a, dtype=float)
        b = np.asarray(b, dtype=float)
        sm = 0.5 * a + 0.5 * b
        base = self.at(sm)
        vel = self.velocity_over(a, b)
        ds = Iv(dn(a - sm), up(b - sm))[:, None]
        return base + vel * ds


class JumpPathV:
    """l0(lam) = l0_before + lam (l0_start - l0_before) of each record (n_rec, m)."""

    kind = "jump"

    def __init__(self, l0_before, l0_start):
        self.before = np.asarray(l0_before, dtype=float)
        self.after = np.asarray(l0_start, dtype=float)
        self.end = np.ones(self.before.shape[0])
        self.usable = np.ones(self.before.shape[0], dtype=bool)

    def take(self, idx) -> JumpPathV:
        out = JumpPathV.__new__(JumpPathV)
        out.before, out.after, out.end = self.before[idx], self.after[idx], self.end[idx]
        out.usable = self.usable[idx]
        return out

    def float(self, lam) -> np.ndarray:
        lam = np.asarray(lam, dtype=float)[:, None]
        return np.where(lam == 1.0, self.after, self.before + lam * (self.after - self.before))

    def at(self, lam) -> Iv:
        lam = np.asarray(lam, dtype=float)
        return self.over(lam, lam)

    def velocity_over(self, a, b) -> Iv:
        """d l0 / d lam = l0_start - l0_before (n_rec, m) m."""
        return Iv(self.after) - self.before

    def over(self, a, b) -> Iv:
        a = np.asarray(a, dtype=float)[:, None]
        b = np.asarray(b, dtype=float)[:, None]
        delta = Iv(self.after) - self.before
        val = delta * Iv(a, b) + self.before
        exact_end = (a == 1.0) & (b == 1.0)
        return Iv(np.where(exact_end, self.after, val.lo), np.where(exact_end, self.after, val.hi))
