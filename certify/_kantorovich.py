"""The paper's Kantorovich test over a time interval, with dt halving.

Theorem (Kantorovich; Tapia 1971), infinity norms. Let x0 be a point, Gamma0 = J(x0)^-1 with
||Gamma0|| <= A0, ||Gamma0 F(x0)|| <= B0, U the ball ||x - x0|| <= 2 B0, and
sum_k |d2 F_i / dx_j dx_k| <= C on U for all i, j. Then J is Lipschitz on U with constant
n C, and if 2 n A0 B0 C <= 1 (condition (A)) F has exactly one zero in U, the limit of
Newton's iteration from x0. (The paper prints the ball radius as B0 and condition 2 as
<= 2 B0; the form above is the one the standard proof gives with the same condition (A).)

With l0 ranging in the ball vector L of the time interval, F(x0, L), J(x0, L), Gamma0 and the
Hessians are enclosures over L, so the conclusion holds for every l0 in L at once.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from flint import arb, arb_mat

from ._intervals import Jet, mat_norm_inf, vec_norm_inf


@dataclasses.dataclass(frozen=True)
class KantorovichResult:
    """A0, B0, C (upper bounds, floats), product = 2 n A0 B0 C, and the ball U (n balls)."""

    valid: bool
    a0: float
    b0: float
    c: float
    product: float
    box: list | None
    reason: str = ""


def kantorovich_test(system, x0: Sequence[arb], l0: Sequence) -> KantorovichResult:
    """Conditions 1-4 of the theorem at the point x0 (n exact balls) for l0 in L (m balls)."""
    n = system.n
    nan = float("nan")
    jets = Jet.variables(list(x0))
    out = system.residual(jets, l0, "arb")
    fx = arb_mat([[e.v] for e in out])
    jac = arb_mat([[e.g[0, k] for k in range(n)] for e in out])
    try:
        gamma = jac.inv()
    except ZeroDivisionError:
        return KantorovichResult(
            False, nan, nan, nan, nan, None, "interval Jacobian not invertible"
        )
    a0 = mat_norm_inf(gamma)
    b0 = vec_norm_inf([(gamma * fx)[i, 0] for i in range(n)])
    radius = 2 * b0
    ball_u = [x + arb(0, float(radius.upper()) * (1 + 1e-12)) for x in x0]
    jets2 = Jet.variables(ball_u, second=True)
    try:
        out2 = system.residual(jets2, l0, "arb")
    except ZeroDivisionError:
        return KantorovichResult(
            False, float(a0), float(b0), nan, nan, None, "Hessian undefined on U"
        )
    c = arb(0)
    for e in out2:
        h = e.h
        for j in range(n):
            s = arb(0)
            for k in range(n):
                s += h[j, k].abs_upper()
            c = c.max(s)
    c = c.abs_upper()
    prod = (2 * n * a0 * b0 * c).abs_upper()
    valid = bool(prod <= 1)
    return KantorovichResult(
        valid,
        float(a0.upper()),
        float(b0.upper()),
        float(c.upper()),
        float(prod.upper()),
        ball_u if valid else None,
        "" if valid else "condition (A) fails",
    )
