"""Krawczyk existence-and-uniqueness test with epsilon-inflation (INTLAB `verifynlss`).

For a point x~ (n,), a preconditioner R ~ J(x~)^-1 (any real matrix) and a box Y with
x~ in Y, the Krawczyk operator

    K(Y) = x~ - R F(x~, L) + (I - R J(Y, L)) (Y - x~)

encloses every zero in Y of F(., l0), for every l0 in the ball vector L. If K(Y) lies in the
interior of Y then, for every l0 in L, F(., l0) has exactly one zero in Y, and it lies in K(Y)
(Krawczyk 1969, Rump 1983). The mean-value argument behind K needs the segment from x~ to
each point of Y inside the box where J is enclosed, hence x~ must lie in Y: we work in
correction coordinates Y - x~ and always hull them with 0 (a box that excludes x~ is refused).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from flint import arb, arb_mat

from ._intervals import Jet, hull, strictly_inside, width


@dataclasses.dataclass(frozen=True)
class KrawczykResult:
    """Outcome of one Krawczyk test.

    box: the uniqueness domain Y (n balls); enclosure: K(Y) inside Y (n balls), holding the
    unique zero for every l0 in L; iterations: inflation steps used; contraction: upper
    bound of the infinity norm of I - R J(Y).
    """

    success: bool
    box: list | None
    enclosure: list | None
    iterations: int
    contraction: float
    reason: str = ""


def jacobian_ball(system, box: Sequence[arb], l0: Sequence) -> tuple[list, arb_mat]:
    """(F (n,), J (n, n)) enclosures over the ball vector `box` and rest lengths `l0`."""
    jets = Jet.variables(list(box))
    out = system.residual(jets, l0, "arb")
    n = system.n
    rows = []
    for e in out:
        rows.append([e.g[0, k] for k in range(n)])
    return [e.v for e in out], arb_mat(rows)


def residual_ball(system, point: Sequence[arb], l0: Sequence) -> list[arb]:
    return system.residual(list(point), l0, "arb")


def _norm_inf(m: arb_mat) -> float:
    best = 0.0
    for i in range(m.nrows()):
        s = 0.0
        for j in range(m.ncols()):
            s += float(m[i, j].abs_upper())
        best = max(best, s)
    return best


def krawczyk_operator(
    system, center: Sequence[arb], corr: Sequence[arb], l0: Sequence, precond: arb_mat
) -> tuple[list[arb], float]:
    """K(Y) - x~ for Y = x~ + corr (corr must contain 0) and the bound of |I - R J(Y)|."""
    if not all(c.contains(0) for c in corr):
        raise ValueError("Krawczyk: the box must contain the point x~ (unsound otherwise)")
    n = system.n
    fx = residual_ball(system, center, l0)
    box = [c + y for c, y in zip(center, corr, strict=True)]
    _, jac = jacobian_ball(system, box, l0)
    eye = arb_mat(n, n)
    for i in range(n):
        eye[i, i] = 1
    cmat = eye - precond * jac
    rf = precond * arb_mat([[f] for f in fx])
    cy = cmat * arb_mat([[y] for y in corr])
    return [-rf[i, 0] + cy[i, 0] for i in range(n)], _norm_inf(cmat)


def krawczyk_test(
    system, center: Sequence[arb], box: Sequence[arb], l0: Sequence, precond: arb_mat
) -> KrawczykResult:
    """One Krawczyk test on an explicit box (n balls) that must contain `center`."""
    if not all(b.contains(c) for b, c in zip(box, center, strict=True)):
        raise ValueError("Krawczyk: the box excludes the point x~; refusing an unsound test")
    corr = [b - c for b, c in zip(box, center, strict=True)]
    corr = [y.union(arb(0)) for y in corr]
    k, nrm = krawczyk_operator(system, center, corr, l0, precond)
    ok = strictly_inside(k, corr)
    enc = [c + y for c, y in zip(center, k, strict=True)] if ok else None
    return KrawczykResult(ok, list(box) if ok else None, enc, 1, nrm)


def preconditioner(system, center_float: np.ndarray, l0_float: np.ndarray) -> arb_mat | None:
    """R = float inverse of J at the point, as an exact arb matrix (None if singular)."""
    _, jac = system.float_residual_jacobian(center_float, l0_float)
    if not np.all(np.isfinite(jac)):
        return None
    try:
        inv = np.linalg.inv(jac)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(inv)):
        return None
    return arb_mat([[arb(float(x)) for x in row] for row in inv])


def verify_root(
    system,
    center: Sequence[arb],
    center_float: np.ndarray,
    l0: Sequence,
    l0_float: np.ndarray,
    spread: Sequence[float] | None = None,
    max_iter: int = 12,
) -> KrawczykResult:
    """Epsilon-inflation search for a Krawczyk box around `center` (n exact balls).

    spread (n,): optional a-priori radii (e.g. how far the float solution moves over the time
    range of L) used to seed the first box.
    """
    precond = preconditioner(system, center_float, l0_float)
    if precond is None:
        return KrawczykResult(False, None, None, 0, float("inf"), "singular Jacobian")
    n = system.n
    fx = residual_ball(system, center, l0)
    rf = precond * arb_mat([[f] for f in fx])
    x = [-rf[i, 0] for i in range(n)]
    if spread is not None:
        x = [xi + arb(0, float(s)) for xi, s in zip(x, spread, strict=True)]
    nrm = float("inf")
    tiny = 1e-300
    for it in range(1, max_iter + 1):
        y = []
        for xi, c in zip(x, center, strict=True):
            r = float(xi.rad()) + float(xi.mid().abs_upper())
            scale = max(abs(float(c.mid())), 1.0)
            y.append(arb(0, 1.1 * r + 1e-30 * scale + tiny))
        y = hull(y, [arb(0)] * n)
        try:
            k, nrm = krawczyk_operator(system, center, y, l0, precond)
        except ZeroDivisionError:
            return KrawczykResult(False, None, None, it, nrm, "division by a ball containing 0")
        if not all(ki.is_finite() for ki in k):
            return KrawczykResult(False, None, None, it, nrm, "non-finite enclosure")
        if strictly_inside(k, y):
            box = [c + yi for c, yi in zip(center, y, strict=True)]
            enc = [c + ki for c, ki in zip(center, k, strict=True)]
            return KrawczykResult(True, box, enc, it, nrm)
        x = k
    return KrawczykResult(False, None, None, max_iter, nrm, "no inclusion after inflation")


def contract(
    system,
    box: Sequence[arb],
    l0: Sequence,
    l0_float: np.ndarray,
    rounds: int = 3,
    precond: arb_mat | None = None,
):
    """Krawczyk contraction K(Y) ∩ Y of a box (n balls) for the rest lengths L.

    Keeps every zero of F(., l0), l0 in L, that lies in the box; the centre is the box
    midpoint (inside by construction). Returns the contracted box, or None if K(Y) ∩ Y is
    empty (no zero in the box). precond: a fixed R (else the float inverse at each centre).
    """
    cur = list(box)
    for _ in range(rounds):
        center = [b.mid() for b in cur]
        center_f = np.array([float(c) for c in center])
        r = precond if precond is not None else preconditioner(system, center_f, l0_float)
        if r is None:
            return cur
        corr = [b - c for b, c in zip(cur, center, strict=True)]
        try:
            k, _ = krawczyk_operator(system, center, corr, l0, r)
        except ZeroDivisionError:
            return cur
        new = []
        for c, ki, b in zip(center, k, cur, strict=True):
            kb = c + ki
            if not kb.overlaps(b):
                return None
            new.append(kb.intersection(b))
        shrink = max(width(a) for a in new) / max(max(width(b) for b in cur), 1e-300)
        cur = new
        if shrink > 0.9:
            break
    return cur
