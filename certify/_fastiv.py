"""Interval arithmetic on NumPy float64 arrays with outward rounding (no rounding-mode switch).

`Iv(lo, hi)` holds arrays of lower and upper bounds (any shape, broadcasting like NumPy).
Every operation computes its bounds with the correctly rounded IEEE operation (round to
nearest, NumPy's default and only mode) and then widens them outward:

    up(r) = fl(r + fl(fl(|r| 2^-52) + 2^-1022)),   dn(r) = fl(r - fl(fl(|r| 2^-52) + 2^-1022))

Soundness (docs/certify.md): for a finite float r let c = fl(fl(|r| 2^-52) + 2^-1022). Then
c >= succ(r) - r (for |r| >= 2^-970 the product |r| 2^-52 is exact and at least one ulp of r;
below, c >= 2^-1022, more than an ulp there), hence up(r) = fl(r + c) >= succ(r) by the
monotonicity of rounding. A real v that rounds to r satisfies v <= (r + succ(r)) / 2 < succ(r),
or, under flush-to-zero, |v| < 2^-1022 <= up(0). So up(fl(x op y)) >= x op y for floats x, y
(likewise dn), whether subnormals are kept or flushed; an overflow gives +-inf, which stays a
bound. NaN propagates and makes every later test fail (never a proof).

Products of matrices go through BLAS (`A @ B`) with an a-priori error bound instead
(`matmul_enclose`): for any summation order, with or without fused multiply-add, a k-term dot
product satisfies |fl(a.b) - a.b| <= gamma_k |a|.|b| + k 2^-1022, gamma_k = k u / (1 - k u),
u = 2^-53 (Higham, Accuracy and Stability of Numerical Algorithms, 2nd ed., section 3.1,
with the underflow term; the bound holds for any order of the additions, which is all that
BLAS may change; Strassen-type algorithms are not used by the BLAS libraries NumPy ships).
"""

from __future__ import annotations

import numpy as np

ULP1 = 2.0**-52  # the spacing of floats in [1, 2)
ETA = 2.0**-1022  # the smallest normal float
U = 2.0**-53  # unit roundoff
INF = np.inf


def up(x):
    """A float >= every real that rounds to x (x: a correctly rounded result or an exact float)."""
    t = np.abs(x)
    t *= ULP1
    t += ETA
    t += x
    return t


def dn(x):
    """A float <= every real that rounds to x."""
    t = np.abs(x)
    t *= -ULP1
    t -= ETA
    t += x
    return t


def up_nonneg(x):
    """up(x) for x >= 0 (one operation less)."""
    t = x * ULP1
    t += ETA
    t += x
    return t


class Iv:
    """Arrays of closed intervals [lo, hi]; NumPy broadcasting and indexing semantics."""

    __slots__ = ("lo", "hi")
    __array_ufunc__ = None  # make ndarray op Iv call Iv's reflected operators

    def __init__(self, lo, hi=None):
        self.lo = np.asarray(lo, dtype=float)
        self.hi = self.lo if hi is None else np.asarray(hi, dtype=float)

    # -- structure -----------------------------------------------------------------------
    @property
    def shape(self):
        return np.broadcast_shapes(self.lo.shape, self.hi.shape)

    # A point interval (lo is hi, the same array: `Iv(x)`) stays one through indexing, and a
    # product with it takes two products instead of four (the same bounds: with lo = hi the
    # four products are two pairs of equal ones).
    def __getitem__(self, idx) -> Iv:
        if self.hi is self.lo:
            return Iv(self.lo[idx])
        return Iv(self.lo[idx], self.hi[idx])

    def __repr__(self) -> str:
        return f"Iv(lo={self.lo!r}, hi={self.hi!r})"

    def broadcast_to(self, shape) -> Iv:
        return Iv(np.broadcast_to(self.lo, shape), np.broadcast_to(self.hi, shape))

    def reshape(self, *shape) -> Iv:
        return Iv(self.lo.reshape(*shape), self.hi.reshape(*shape))

    def swapaxes(self, a: int, b: int) -> Iv:
        if self.hi is self.lo:
            return Iv(np.swapaxes(self.lo, a, b))
        return Iv(np.swapaxes(self.lo, a, b), np.swapaxes(self.hi, a, b))

    # -- arithmetic ----------------------------------------------------------------------
    def __neg__(self) -> Iv:
        return Iv(-self.hi, -self.lo)

    def __add__(self, o) -> Iv:
        if isinstance(o, Iv):
            return Iv(dn(self.lo + o.lo), up(self.hi + o.hi))
        return Iv(dn(self.lo + o), up(self.hi + o))

    __radd__ = __add__

    def __sub__(self, o) -> Iv:
        if isinstance(o, Iv):
            return Iv(dn(self.lo - o.hi), up(self.hi - o.lo))
        return Iv(dn(self.lo - o), up(self.hi - o))

    def __rsub__(self, o) -> Iv:
        return Iv(dn(o - self.hi), up(o - self.lo))

    def __mul__(self, o) -> Iv:
        if isinstance(o, Iv):
            if o.hi is o.lo:
                o = o.lo  # a point: the float-array case below
            elif self.hi is self.lo:
                return o * self.lo
        if isinstance(o, Iv):
            p1, p2 = self.lo * o.lo, self.lo * o.hi
            p3, p4 = self.hi * o.lo, self.hi * o.hi
            lo = np.minimum(np.minimum(p1, p2), np.minimum(p3, p4))
            hi = np.maximum(np.maximum(p1, p2), np.maximum(p3, p4))
            return Iv(dn(lo), up(hi))
        if isinstance(o, float):
            if o >= 0:
                return Iv(dn(self.lo * o), up(self.hi * o))
            return Iv(dn(self.hi * o), up(self.lo * o))
        o = np.asarray(o, dtype=float)
        p1, p2 = self.lo * o, self.hi * o
        return Iv(dn(np.minimum(p1, p2)), up(np.maximum(p1, p2)))

    __rmul__ = __mul__

    def __truediv__(self, o) -> Iv:
        if not isinstance(o, Iv):
            o = Iv(o)
        ok = (o.lo > 0) | (o.hi < 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            q1, q2 = self.lo / o.lo, self.lo / o.hi
            q3, q4 = self.hi / o.lo, self.hi / o.hi
        lo = np.minimum(np.minimum(q1, q2), np.minimum(q3, q4))
        hi = np.maximum(np.maximum(q1, q2), np.maximum(q3, q4))
        return Iv(np.where(ok, dn(lo), -INF), np.where(ok, up(hi), INF))

    def __rtruediv__(self, o) -> Iv:
        return Iv(o) / self

    def sqr(self) -> Iv:
        """x^2 (tighter than x * x: one occurrence of x)."""
        a, b = self.lo * self.lo, self.hi * self.hi
        straddle = (self.lo < 0) & (self.hi > 0)
        lo = np.where(straddle, 0.0, np.maximum(dn(np.minimum(a, b)), 0.0))
        return Iv(lo, up(np.maximum(a, b)))

    # -- set operations ------------------------------------------------------------------
    def intersect(self, o: Iv) -> Iv:
        """Componentwise intersection (empty components have lo > hi)."""
        return Iv(np.maximum(self.lo, o.lo), np.minimum(self.hi, o.hi))

    def hull(self, o: Iv) -> Iv:
        return Iv(np.minimum(self.lo, o.lo), np.maximum(self.hi, o.hi))

    def mid_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """(m, r) floats with [lo, hi] inside [m - r, m + r] (rigorous)."""
        m = 0.5 * self.lo + 0.5 * self.hi
        r = np.maximum(up(self.hi - m), up(m - self.lo))
        return m, r

    def width(self) -> np.ndarray:
        return self.hi - self.lo

    def mag(self) -> np.ndarray:
        """max |x| over the interval (exact)."""
        return np.maximum(np.abs(self.lo), np.abs(self.hi))


def point(x) -> Iv:
    return Iv(np.asarray(x, dtype=float))


def from_mid_rad(m, r) -> Iv:
    """The interval [m - r, m + r] (rounded outward)."""
    return Iv(dn(m - r), up(m + r))


def stack(items, axis: int = -1):
    """np.stack for Iv or float arrays (a mix is promoted to Iv)."""
    if any(isinstance(x, Iv) for x in items):
        ivs = [x if isinstance(x, Iv) else Iv(x) for x in items]
        lo = np.stack(np.broadcast_arrays(*[x.lo for x in ivs]), axis=axis)
        hi = np.stack(np.broadcast_arrays(*[x.hi for x in ivs]), axis=axis)
        return Iv(lo, hi)
    return np.stack(np.broadcast_arrays(*items), axis=axis)


def where(mask, a, b):
    """np.where for Iv or float arrays."""
    if isinstance(a, Iv) or isinstance(b, Iv):
        a = a if isinstance(a, Iv) else Iv(a)
        b = b if isinstance(b, Iv) else Iv(b)
        return Iv(np.where(mask, a.lo, b.lo), np.where(mask, a.hi, b.hi))
    return np.where(mask, a, b)


def total(x, axis: int):
    """Sum along an axis: floats plainly, intervals term by term with outward rounding."""
    if not isinstance(x, Iv):
        return np.sum(x, axis=axis)
    lo = np.moveaxis(x.lo, axis, 0)
    hi = np.moveaxis(x.hi, axis, 0)
    acc = Iv(lo[0], hi[0])
    for k in range(1, lo.shape[0]):
        acc = acc + Iv(lo[k], hi[k])
    return acc


def _phi(k: int) -> float:
    """A float >= gamma_k / (1 - gamma_k) for k u < 0.01 (exact: a multiple of 2^-53)."""
    if k * U >= 0.01:
        raise ValueError(f"dot products of {k} terms: too long for the a-priori bound")
    return 2.0 * (k + 2) * U


def matmul_enclose(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(c, e) with |a @ b - c| <= e entrywise, exactly (c = fl(a @ b) by BLAS).

    exact |a| |b| <= (s + k eta) / (1 - gamma_k) with s = fl(|a| @ |b|), so the error of c is
    at most gamma_k (s + k eta) / (1 - gamma_k) + k eta <= phi_k (s + k eta) + k eta.
    """
    k = a.shape[-1]
    c = a @ b
    s = np.abs(a) @ np.abs(b)
    keta = k * ETA
    e = up_nonneg(up_nonneg(_phi(k) * up_nonneg(s + keta)) + keta)
    return c, e


def matmul_upper(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A float upper bound of a @ b (exact) for a, b >= 0 entrywise."""
    k = a.shape[-1]
    s = a @ b
    keta = k * ETA
    # exact <= (s + k eta) / (1 - gamma_k) <= (s + k eta) (1 + phi_k)
    return up_nonneg(up_nonneg(s + keta) * (1.0 + _phi(k)))


def point_times(r: np.ndarray, x: Iv) -> Iv:
    """Enclosure of r @ x for a float matrix r (..., n, k) and intervals x (..., k, p)."""
    xm, xr = x.mid_rad()
    c, e = matmul_enclose(r, xm)
    rad = up_nonneg(e + matmul_upper(np.abs(r), xr))
    return from_mid_rad(c, rad)


def eye_minus_point_times(r: np.ndarray, x: Iv) -> tuple[np.ndarray, np.ndarray]:
    """(cm, cr): I - r @ X inside [cm - cr, cm + cr], r float (..., n, n), X intervals.

    With c = fl(r @ xm): |r X - c| <= |r| xr + gamma_k |r| |xm| + k eta (any X in x), and
    |r| (xr + phi_k |xm|) <= matmul_upper(|r|, up(xr + phi_k |xm|)): one product for both."""
    xm, xr = x.mid_rad()
    k = r.shape[-1]
    c = r @ xm
    w = up_nonneg(xr + up_nonneg(_phi(k) * np.abs(xm)))
    rad = up_nonneg(matmul_upper(np.abs(r), w) + k * ETA)
    cm = np.eye(k) - c
    # the subtraction's own rounding: at most half an ulp of cm
    return cm, up_nonneg(rad + (np.abs(cm) * ULP1 + ETA))


def iv_times(a: Iv, x: Iv) -> Iv:
    """Enclosure of A @ X for interval matrices a (..., n, k) and x (..., k, p) (mid-rad)."""
    am, ar = a.mid_rad()
    return mr_times(am, ar, x)


def mr_times(am: np.ndarray, ar: np.ndarray, x: Iv) -> Iv:
    """Enclosure of A @ X, A = [am - ar, am + ar] (ar >= 0), X intervals (..., k, p)."""
    xm, xr = x.mid_rad()
    c, e = matmul_enclose(am, xm)
    r1 = matmul_upper(np.abs(am), xr)
    r2 = matmul_upper(ar, up_nonneg(np.abs(xm) + xr))
    return from_mid_rad(c, up_nonneg(up_nonneg(e + r1) + r2))


def concat(items, axis: int = -1):
    """np.concatenate for Iv or float arrays (a mix is promoted to Iv)."""
    if any(isinstance(x, Iv) for x in items):
        ivs = [x if isinstance(x, Iv) else Iv(x) for x in items]
        return Iv(
            np.concatenate([np.broadcast_to(x.lo, x.shape) for x in ivs], axis=axis),
            np.concatenate([np.broadcast_to(x.hi, x.shape) for x in ivs], axis=axis),
        )
    return np.concatenate(items, axis=axis)
