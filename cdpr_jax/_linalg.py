"""Small dense linear algebra written out for 6x6 systems.

A hand-written Cholesky factorisation and solve beat a LAPACK call per matrix under vmap on
CPU (see PERFORMANCE notes); the loops run over a static size and are unrolled at trace time.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["spd_factor", "cholesky_solve", "spd_solve"]


def spd_factor(a):
    """Cholesky factor L (n, n) of a symmetric matrix, and whether it is positive definite.

    Works column by column on the lower triangle; a non-positive pivot marks the matrix as
    not positive definite (the factor is then meaningless).
    """
    n = a.shape[-1]
    cols = []
    ok = jnp.asarray(True)
    for j in range(n):
        v = a[:, j]
        for lk in cols:
            v = v - lk * lk[j]
        pivot = v[j]
        ok = ok & (pivot > 0)
        inv = 1.0 / jnp.sqrt(jnp.where(pivot > 0, pivot, 1.0))
        mask = jnp.arange(n) >= j
        cols.append(jnp.where(mask, v * inv, 0.0))
    return jnp.stack(cols, axis=1), ok


def cholesky_solve(factor, b):
    """Solve (L L^T) x = b for x, given the Cholesky factor L."""
    n = factor.shape[-1]
    y = []
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - factor[i, k] * y[k]
        y.append(s / factor[i, i])
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - factor[k, i] * x[k]
        x[i] = s / factor[i, i]
    return jnp.stack(x)


def spd_solve(a, b):
    """x = a^-1 b for symmetric positive definite a, and the positive-definiteness flag."""
    factor, ok = spd_factor(a)
    return cholesky_solve(factor, b), ok
