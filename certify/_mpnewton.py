"""Float and multiprecision Newton for the point problem F(z, l0(s)) = 0.

The float Newton uses the analytic Jacobian from `Jet`. The multiprecision refinement
(mpmath) evaluates F in mp and solves with the float Jacobian (a simplified Newton): each
step multiplies the error by about cond(J) * 1e-16, so a handful of steps reach any precision.
This is the paper's remedy when the float point is not accurate enough for the tests.
"""

from __future__ import annotations

import mpmath
import numpy as np
from flint import arb, fmpz

from ._system import System


class NewtonFailed(RuntimeError):
    """The Newton iteration did not converge (singular Jacobian or no nearby root)."""


def float_newton(
    system: System, l0: np.ndarray, z0: np.ndarray, tol: float = 1e-13, max_iter: int = 40
) -> np.ndarray:
    """Root z (n,) of F(., l0) near z0 (n,) in float64; raises NewtonFailed."""
    z = np.array(z0, dtype=float)
    for _ in range(max_iter):
        f, jac = system.float_residual_jacobian(z, l0)
        try:
            step = np.linalg.solve(jac, f)
        except np.linalg.LinAlgError as exc:
            raise NewtonFailed("singular Jacobian") from exc
        if not np.all(np.isfinite(step)):
            raise NewtonFailed("non-finite Newton step")
        z = z - step
        if np.max(np.abs(step)) <= tol * max(1.0, np.max(np.abs(z))):
            return z
    f, _ = system.float_residual_jacobian(z, l0)
    if np.max(np.abs(f)) < 1e-9:
        return z
    raise NewtonFailed("float Newton did not converge")


def mp_refine(
    system: System, s: float, z0: np.ndarray, dps: int, max_iter: int = 12
) -> list[mpmath.mpf]:
    """Root z (n,) of F(., l0(s)) refined to about `dps` digits (mpmath) from the float z0.

    s: the parameter of `system.path` (time in the period, or lam of a jump)."""
    with mpmath.workdps(dps):
        l0 = system.path.mp(s)
        l0f = np.array([float(x) for x in l0])
        _, jac = system.float_residual_jacobian(z0, l0f)
        try:
            lu = np.linalg.inv(jac)
        except np.linalg.LinAlgError as exc:
            raise NewtonFailed("singular Jacobian") from exc
        z = [mpmath.mpf(float(x)) for x in z0]
        target = mpmath.mpf(10) ** (-dps + 3)
        for _ in range(max_iter):
            f = system.residual(z, l0, "mp")
            # the float inverse applied in mp: a contraction with rate ~ cond * 1e-16
            step = [
                mpmath.fsum(mpmath.mpf(float(lu[i, j])) * f[j] for j in range(system.n))
                for i in range(system.n)
            ]
            z = [zi - di for zi, di in zip(z, step, strict=True)]
            size = max(abs(d) for d in step)
            if size <= target * max(1, max(abs(x) for x in z)):
                break
        else:
            raise NewtonFailed("mp Newton did not converge")
        return z


def mp_to_arb(x: mpmath.mpf) -> arb:
    """Exact conversion of an mpf to an arb (no rounding)."""
    sign, man, exp, _ = x._mpf_
    if not man:
        return arb(0)
    out = arb(fmpz(int(man))) * arb(2) ** int(exp)
    return -out if sign else out


def mp_newton(system: System, s, z0: list, dps: int = 50, max_iter: int = 60) -> list:
    """Root z (n,) of F(., l0(s)) by a full Newton in mpmath at `dps` digits (mp Jets).

    Independent of the float backend; used as the reference root in tests.
    """
    from ._intervals import Jet

    with mpmath.workdps(dps):
        z = [mpmath.mpf(x) for x in z0]
        l0 = system.path.mp(s)
        n = system.n
        for _ in range(max_iter):
            jets = [
                Jet(
                    z[k],
                    np.array(
                        [mpmath.mpf(1) if i == k else mpmath.mpf(0) for i in range(n)], dtype=object
                    ),
                )
                for k in range(n)
            ]
            out = system.residual(jets, l0, "mp")
            f = mpmath.matrix([e.v for e in out])
            jac = mpmath.matrix([[e.g[i] for i in range(n)] for e in out])
            step = mpmath.lu_solve(jac, f)
            z = [z[i] - step[i] for i in range(n)]
            if mpmath.norm(step, mpmath.inf) < mpmath.mpf(10) ** (-dps + 5):
                return z
        raise NewtonFailed("mp Newton did not converge")
