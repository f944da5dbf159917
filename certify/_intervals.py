"""Ball arithmetic helpers on python-flint and a small forward-mode AD type (`Jet`).

Everything rigorous in `certify` goes through `flint.arb` balls: every operation rounds
outward, so an arb result contains the exact result for every point of its inputs. The
working precision is python-flint's global `ctx.prec` (bits); `precision(bits)` sets it for a
block and restores it afterwards (certify runs one verification per process at a time).

`Jet` carries a value, its gradient (a 1 x n `arb_mat` row, or a NumPy row for the float
backend) and optionally its Hessian (n x n `arb_mat`), so that one evaluation of the system
code gives F, its Jacobian and (for Kantorovich) its second derivatives, all as enclosures
when the inputs are balls.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Sequence

import numpy as np
from flint import arb, arb_mat, ctx


@contextlib.contextmanager
def precision(bits: int) -> Iterator[None]:
    """Set the arb working precision (bits) inside the block."""
    old = ctx.prec
    ctx.prec = int(bits)
    try:
        yield
    finally:
        ctx.prec = old


def ball(lo: float, hi: float) -> arb:
    """The smallest arb ball (up to radius rounding) containing the float interval [lo, hi]."""
    if lo == hi:
        return arb(lo)
    return arb(lo).union(arb(hi))


def lower(x: arb) -> float:
    """A float <= every point of x (outward rounded)."""
    return math.nextafter(float(x.lower()), -math.inf)


def upper(x: arb) -> float:
    """A float >= every point of x (outward rounded)."""
    return math.nextafter(float(x.upper()), math.inf)


def mid(x: arb) -> float:
    return float(x.mid())


def width(x: arb) -> float:
    return 2.0 * float(x.rad())


def mag(x: arb) -> arb:
    """Upper bound of |x| as an exact arb."""
    return x.abs_upper()


def box_lower(xs: Sequence[arb]) -> np.ndarray:
    return np.array([lower(x) for x in xs])


def box_upper(xs: Sequence[arb]) -> np.ndarray:
    return np.array([upper(x) for x in xs])


def box_from_bounds(lo: Sequence[float], hi: Sequence[float]) -> list[arb]:
    return [ball(float(a), float(b)) for a, b in zip(lo, hi, strict=True)]


def inflate(xs: Sequence[arb], rel: float, abs_: float) -> list[arb]:
    """Epsilon-inflation: each ball widened by rel * its radius + abs_ (radius units)."""
    out = []
    for x in xs:
        r = float(x.rad()) * rel + abs_
        out.append(x + arb(0, r))
    return out


def hull(a: Sequence[arb], b: Sequence[arb]) -> list[arb]:
    return [x.union(y) for x, y in zip(a, b, strict=True)]


def strictly_inside(inner: Sequence[arb], outer: Sequence[arb]) -> bool:
    """True when every inner ball lies in the interior of the matching outer ball."""
    return all(o.contains_interior(i) for i, o in zip(inner, outer, strict=True))


def inside(inner: Sequence[arb], outer: Sequence[arb]) -> bool:
    return all(o.contains(i) for i, o in zip(inner, outer, strict=True))


def intersect(a: Sequence[arb], b: Sequence[arb]) -> list[arb] | None:
    """Componentwise intersection, or None when some component is empty."""
    out = []
    for x, y in zip(a, b, strict=True):
        if not x.overlaps(y):
            return None
        out.append(x.intersection(y))
    return out


def max_width(xs: Sequence[arb]) -> float:
    return max(width(x) for x in xs)


def positive(x: arb) -> bool:
    return x > 0


def negative(x: arb) -> bool:
    return x < 0


def mat_from_rows(rows: Sequence[Sequence[arb]]) -> arb_mat:
    return arb_mat([list(r) for r in rows])


def mat_norm_inf(m: arb_mat) -> arb:
    """Upper bound of the infinity norm (max row sum of magnitudes) of every matrix in m."""
    best = arb(0)
    for i in range(m.nrows()):
        s = arb(0)
        for j in range(m.ncols()):
            s += mag(m[i, j])
        best = best.max(s)
    return mag(best)


def vec_norm_inf(xs: Sequence[arb]) -> arb:
    best = arb(0)
    for x in xs:
        best = best.max(mag(x))
    return mag(best)


class Jet:
    """Value, gradient and optional Hessian of one scalar; closed under + - * /.

    `g` is a 1 x n `arb_mat` (ball backend) or a (n,) NumPy float array (float backend);
    `h` an n x n `arb_mat` or None (first order only).
    """

    __slots__ = ("v", "g", "h")

    def __init__(self, v, g, h=None):
        self.v = v
        self.g = g
        self.h = h

    @staticmethod
    def variables(values: Sequence, second: bool = False) -> list[Jet]:
        """Independent variables x_k with unit gradients (balls -> arb_mat rows)."""
        n = len(values)
        out = []
        use_arb = isinstance(values[0], arb)
        for k, v in enumerate(values):
            if use_arb:
                g = arb_mat(1, n)
                g[0, k] = 1
                h = arb_mat(n, n) if second else None
            else:
                g = np.zeros(n)
                g[k] = 1.0
                h = None
            out.append(Jet(v, g, h))
        return out

    def _scale(self, c) -> Jet:
        return Jet(self.v * c, self.g * c, None if self.h is None else self.h * c)

    def __add__(self, o):
        if isinstance(o, Jet):
            h = None if self.h is None or o.h is None else self.h + o.h
            return Jet(self.v + o.v, self.g + o.g, h)
        return Jet(self.v + o, self.g, self.h)

    __radd__ = __add__

    def __neg__(self):
        return Jet(-self.v, -self.g, None if self.h is None else -self.h)

    def __sub__(self, o):
        if isinstance(o, Jet):
            h = None if self.h is None or o.h is None else self.h - o.h
            return Jet(self.v - o.v, self.g - o.g, h)
        return Jet(self.v - o, self.g, self.h)

    def __rsub__(self, o):
        return (-self) + o

    def __mul__(self, o):
        if not isinstance(o, Jet):
            return self._scale(o)
        g = self.g * o.v + o.g * self.v
        h = None
        if self.h is not None and o.h is not None:
            cross = self.g.transpose() * o.g
            h = self.h * o.v + o.h * self.v + cross + cross.transpose()
        return Jet(self.v * o.v, g, h)

    __rmul__ = __mul__

    def recip(self) -> Jet:
        r = 1 / self.v
        r2 = r * r
        g = self.g * (-r2)
        h = None
        if self.h is not None:
            h = self.h * (-r2) + (self.g.transpose() * self.g) * (2 * r2 * r)
        return Jet(r, g, h)

    def __truediv__(self, o):
        if isinstance(o, Jet):
            return self * o.recip()
        return self._scale(1 / o)

    def __rtruediv__(self, o):
        return self.recip() * o


def value(x):
    """The value part of a Jet (or x itself)."""
    return x.v if isinstance(x, Jet) else x
