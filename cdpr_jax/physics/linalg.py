"""Small dense linear algebra written out for 6x6 systems.

A hand-written Cholesky factorisation and solve beat a LAPACK call per matrix under vmap on
CPU (see PERFORMANCE notes); the loops run over a static size and are unrolled at trace time.
The simulator's compiled programs call no LAPACK kernel at all (see `sym_eig` for why).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["spd_factor", "cholesky_solve", "spd_solve", "sym_eig", "sym_solve"]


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


# Round-robin pairing of the indices 0..n-1 (n even): n - 1 rounds of n/2 disjoint pairs that
# together visit every pair once (one cyclic Jacobi sweep).
def _round_robin(n: int) -> list[list[tuple[int, int]]]:
    ring = list(range(n))
    rounds = []
    for _ in range(n - 1):
        rounds.append([tuple(sorted((ring[i], ring[n - 1 - i]))) for i in range(n // 2)])
        ring = [ring[0], ring[-1], *ring[1:-1]]
    return rounds


# 6x6 (measured on 2000 random spectra over 18 decades): eigenvalue error / |a| 6e-8 after
# 4 sweeps, 2e-12 after 5, round-off (2e-15) from 6 on; two more are margin.
JACOBI_SWEEPS = 8


def sym_eig(a, sweeps: int = JACOBI_SWEEPS, ascending: bool = True):
    """Eigenvalues and eigenvectors (columns) of a small symmetric matrix; in ascending order
    unless `ascending` is False (then in no particular order, which saves a sort).

    Cyclic Jacobi rotations, a fixed number of sweeps, each sweep n - 1 rounds of n/2
    disjoint plane rotations applied as one orthogonal matrix. No LAPACK call: batched
    LAPACK kernels on CPU fan out onto XLA's intra-op thread pool and wait for it, which
    deadlocks when every pool thread is already running a device's program (the sample
    axis sharded over host devices). Errors: a few ulps of |a|, as LAPACK's (tested).
    """
    n = a.shape[-1]
    if n % 2:
        raise ValueError(f"sym_eig: the rounds of disjoint rotations need an even size, got {n}")
    lam, vec = _jacobi(a, sweeps)
    if not ascending:
        return lam, vec
    order = jnp.argsort(lam)
    return lam[order], vec[:, order]


@functools.partial(jax.jit, static_argnums=1)
def _jacobi(a, sweeps: int):
    """Cyclic Jacobi on a symmetric matrix of even size: (diagonal, rotations), unsorted.
    A `jax.jit` function, so that a program that calls it in several places traces it once."""
    n = a.shape[-1]
    eye = jnp.eye(n, dtype=a.dtype)
    rounds = _round_robin(n)

    # The rounds as tables indexed by the round, so that one loop body serves every round:
    # XLA then compiles one round's kernels, not n - 1 copies of them in every sweep (the
    # same arithmetic in the same order, a sign now an exact product by +-1, so the same
    # floats; docs/performance.md, "Compilation"). Per round r: its pairs (first[r, j],
    # second[r, j]); per index i, the slot of its pair, its sign (+1 for p, -1 for q) and its
    # partner (the permutation P).
    first = np.array([[p for p, _ in pairs] for pairs in rounds])
    second = np.array([[q for _, q in pairs] for pairs in rounds])
    slot = np.zeros((len(rounds), n), dtype=int)
    sign = np.zeros((len(rounds), n))
    swap = np.zeros((len(rounds), n, n))
    for r, pairs in enumerate(rounds):
        for j, (p, q) in enumerate(pairs):
            slot[r, p] = slot[r, q] = j
            sign[r, p], sign[r, q] = 1.0, -1.0
            swap[r, p, q] = swap[r, q, p] = 1.0  # row i has its 1 at column partner(i)

    def rotation(a, r):
        # round r's rotation g = diag(c) + diag(u) P, P the permutation that swaps each pair:
        # g[p, p] = g[q, q] = c, g[p, q] = s, g[q, p] = -s
        p, q = jnp.asarray(first)[r], jnp.asarray(second)[r]
        apq = a[p, q]
        tau = (a[q, q] - a[p, p]) / (2.0 * jnp.where(apq == 0, 1.0, apq))
        root = jnp.where(jnp.abs(tau) < 1e150, jnp.sqrt(1.0 + tau * tau), jnp.abs(tau))
        t = jnp.where(tau >= 0, 1.0, -1.0) / (jnp.abs(tau) + root)
        t = jnp.where(apq == 0, 0.0, t)
        c = 1.0 / jnp.sqrt(1.0 + t * t)
        at = jnp.asarray(slot)[r]
        u = jnp.asarray(sign)[r] * (t * c)[at]
        return jnp.diag(c[at]) + u[:, None] * jnp.asarray(swap)[r]

    def one_round(i, carry):  # round i % (n - 1) of sweep i // (n - 1)
        a, v = carry
        g = rotation(a, i % len(rounds))
        a = g.T @ a @ g
        a = 0.5 * (a + a.T)
        v = v @ g
        return a, v

    a = 0.5 * (a + a.T)
    a, v = jax.lax.fori_loop(0, sweeps * len(rounds), one_round, (a, eye))
    return jnp.diagonal(a), v


def sym_solve(a, b):
    """x = a^-1 b for a symmetric (possibly indefinite) nonsingular a, via `sym_eig`."""
    lam, vec = sym_eig(a, ascending=False)
    return vec @ ((vec.T @ b) / lam)
