"""All zeros in time of the event functions psi_j(T) = |A_j B_j(z(T))|^2 - l0_j(T)^2.

T is the parameter of the system's rest-length path (`_paths`): the time in a period, or the
parameter lam of a jump's continuation path (the same search in both).

Inside a piece [a, b] certified by Krawczyk, the pose z(T) is the unique zero of F(., l0(T))
in the piece box for every T, and a smooth function of T (the Jacobian is regular on the
box). The modified systems of the paper (F = 0 and rho_j = l0_j(T), T unknown) have a
solution exactly where phi_j(T) = psi_j(z(T), T) vanishes, so we search the zeros of the 1-D
function phi_j on [a, b] by interval bisection:

- exclusion: 0 not in psi_j(Z(S), L(S)), Z(S) the Krawczyk-contracted box over the slice S;
- derivative: phi_j'(S) = grad_z psi_j . dz/dT + d psi_j / dT, with dz/dT the enclosure of
  the solutions of J_z(Z, L) v = -dF/dT(Z, L) (ball Gaussian elimination);
- uniqueness and existence: if 0 is not in phi_j'(S), the interval Newton operator
  N(S) = m - phi_j(m) / phi_j'(S) is empty in S (no zero) or, inside S, proves exactly one
  simple zero, whose sign of phi_j' gives the direction of the crossing.

A slice narrower than `min_width` that is neither excluded nor proven stops the search
(tangential contact, a double zero, or insufficient precision): the caller reports undecided.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from flint import arb, arb_mat

from ._intervals import Jet, ball, lower, upper, width
from ._krawczyk import contract, preconditioner


class Unresolved(Exception):
    """The event search could neither exclude nor prove a zero (reason in args[0])."""


@dataclasses.dataclass(frozen=True)
class Crossing:
    """A proven simple zero of phi_j: cable j, time enclosure [lo, hi] (s from t0), slope sign."""

    cable: int
    lo: float
    hi: float
    rising: bool  # phi_j' > 0: the distance overtakes l0 (slack -> taut)


def slope(system, box, s: arb, j: int):
    """Enclosure of phi_j'(T) (m^2/s) for T in s, with the pose in box (n balls), or None."""
    n = system.n
    zl = Jet.variables(list(box) + [s])
    l0 = system.path.ball(s)
    vel = system.path.velocity_ball(s)
    l0j = []
    for li, vi in zip(l0, vel, strict=True):
        g = arb_mat(1, n + 1)
        g[0, n] = vi
        l0j.append(Jet(li, g))
    try:
        out = system.residual(zl[:n], l0j, "arb")
        jz = arb_mat([[e.g[0, k] for k in range(n)] for e in out])
        ft = arb_mat([[-e.g[0, n]] for e in out])
        v = jz.solve(ft)
    except ZeroDivisionError:
        return None
    ps = system.psi(zl[:n], l0j, j, "arb")
    d = ps.g[0, n]
    for k in range(n):
        d += ps.g[0, k] * v[k, 0]
    return d


def _phi(system, box, s: arb, j: int, precond=None, skip: bool = False):
    """Enclosure of phi_j over the slice s and the contracted box (or None if no zero there).

    skip: the box is already the enclosure for this slice (no contraction).
    """
    l0 = system.path.ball(s)
    if skip:
        return system.psi(box, l0, j, "arb"), list(box)
    cbox = contract(system, box, l0, system.path.float(float(s.mid())), precond=precond)
    if cbox is None:
        return None, None
    return system.psi(cbox, l0, j, "arb"), cbox


def _newton(system, box, lo: float, hi: float, j: int, d: arb, precond, check=None):
    """1-D interval Newton on [lo, hi] where phi_j' (enclosed by d) excludes 0."""
    proven = False
    for _ in range(40):
        if check is not None:
            check()
        m = 0.5 * (lo + hi)
        val, _ = _phi(system, box, arb(m), j, precond)
        if val is None:
            return None, False
        cur = ball(lo, hi)
        nn = arb(m) - val / d
        if not nn.overlaps(cur):
            return None, proven
        if cur.contains_interior(nn):
            proven = True
        new = nn.intersection(cur)
        nlo, nhi = lower(new), upper(new)
        nlo, nhi = max(nlo, lo), min(nhi, hi)
        if proven and (nhi - nlo) >= 0.5 * (hi - lo):
            lo, hi = nlo, nhi
            break
        lo, hi = nlo, nhi
        if hi <= lo:
            break
        # tighter slope on the narrowed slice
        _, cbox = _phi(system, box, ball(lo, hi), j, precond)
        if cbox is not None:
            dd = slope(system, cbox, ball(lo, hi), j)
            if dd is not None and not dd.contains(0):
                d = dd
    return (lo, hi), proven


def find_crossings(
    system,
    box,
    a: float,
    b: float,
    j: int,
    min_width: float,
    whole_ok: bool = False,
    check=None,
) -> list[Crossing]:
    """All zeros of phi_j on [a, b] (the path parameter: s from t0, or lam of a jump), box:
    the piece's enclosure (n balls).

    whole_ok: box already encloses the solutions over exactly [a, b] (skip one contraction).
    check: called before each slice and Newton step (the time budget; may raise).

    Raises Unresolved when a slice cannot be decided at `min_width`.
    """
    out: list[Crossing] = []
    stack = [(a, b)]
    precond = None
    while stack:
        if check is not None:
            check()
        lo, hi = stack.pop()
        s = ball(lo, hi)
        whole = lo == a and hi == b
        val, cbox = _phi(system, box, s, j, precond, skip=whole and whole_ok)
        if val is None or not val.contains(0):
            continue
        if precond is None:
            mid_f = np.array([float(x.mid()) for x in box])
            precond = preconditioner(system, mid_f, system.path.float(0.5 * (a + b)))
        d = slope(system, cbox, s, j)
        if d is not None and not d.contains(0):
            res, proven = _newton(system, cbox, lo, hi, j, d, precond, check)
            if res is None:
                continue
            if proven:
                out.append(Crossing(j, res[0], res[1], bool(d > 0)))
                continue
        if hi - lo < min_width:
            raise Unresolved(
                f"cable {j}: event candidate near s={lo:.6g} s not resolved "
                "(tangential contact or precision)"
            )
        mid = 0.5 * (lo + hi)
        stack.append((mid, hi))
        stack.append((lo, mid))
    out.sort(key=lambda c: c.lo)
    return out


def sign_holds(system, box, a: float, c: float, j: int, rising: bool) -> bool:
    """True when phi_j' has the sign `rising` on the whole of [a, c] (box: n balls)."""
    s = ball(a, c)
    _, cbox = _phi(system, box, s, j)
    if cbox is None:
        return False
    d = slope(system, cbox, s, j)
    if d is None:
        return False
    return bool(d > 0) if rising else bool(d < 0)


def widths(box) -> np.ndarray:
    return np.array([width(x) for x in box])
