"""The hand-written small dense linear algebra (no LAPACK in the simulator's programs)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cdpr_jax.physics.linalg import spd_solve, sym_eig, sym_solve


def _spectra(rng, n, count):
    """Symmetric matrices with random eigenvectors and varied spectra: indefinite, spread over
    18 decades, repeated eigenvalues, two large ones above a cluster of small ones."""
    mats = []
    for i in range(count):
        q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        kind = i % 4
        if kind == 0:
            lam = rng.normal(size=n)
        elif kind == 1:
            lam = 10.0 ** rng.uniform(-12.0, 6.0, size=n)
        elif kind == 2:
            lam = np.repeat(rng.normal(size=2), [n - n // 2, n // 2])
        else:
            lam = np.r_[1e6, 1e6, 1e-3 * rng.normal(size=n - 2)]
        a = (q * lam) @ q.T
        mats.append(0.5 * (a + a.T))
    return np.array(mats)


@pytest.mark.parametrize("n", [6, 4, 2])
def test_sym_eig_matches_lapack_and_diagonalises(n):
    a = _spectra(np.random.default_rng(n), n, 200)
    lam, vec = (np.asarray(x) for x in jax.jit(jax.vmap(sym_eig))(jnp.asarray(a)))
    scale = np.linalg.norm(a, 2, axis=(1, 2))[:, None]
    # backward-stable: errors of a few ulps of |a|, eigenvalues ascending like eigvalsh
    bound = np.broadcast_to(1e-14 * scale, lam.shape)
    np.testing.assert_array_less(np.abs(lam - np.linalg.eigvalsh(a)), bound)
    resid = np.abs(a @ vec - vec * lam[:, None, :]).max(axis=1)
    np.testing.assert_array_less(resid, bound)
    gram = np.swapaxes(vec, 1, 2) @ vec
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(n), gram.shape), atol=1e-14)


def test_sym_eig_refuses_an_odd_size():
    with pytest.raises(ValueError, match="even size"):
        sym_eig(jnp.eye(5))


def test_sym_eig_of_a_diagonal_matrix_is_exact():
    d = np.array([3.0, -1.0, 0.0, 2.5, 1e-300, -7.0])
    lam, vec = sym_eig(jnp.diag(d))
    np.testing.assert_array_equal(lam, np.sort(d))
    np.testing.assert_array_equal(np.abs(vec), np.eye(6)[:, np.argsort(d)])


def test_sym_solve_indefinite_and_spd_solve_agree_with_numpy():
    a = _spectra(np.random.default_rng(7), 6, 8)
    b = np.random.default_rng(8).normal(size=(8, 6))
    x = jax.vmap(sym_solve)(jnp.asarray(a), jnp.asarray(b))
    cond = np.linalg.cond(a)
    err = np.abs(np.asarray(x) - np.linalg.solve(a, b[..., None])[..., 0]).max(axis=1)
    scale = np.abs(np.linalg.solve(a, b[..., None])[..., 0]).max(axis=1)
    np.testing.assert_array_less(err, 1e-14 * cond * scale)
    q, _ = np.linalg.qr(np.random.default_rng(9).normal(size=(8, 6, 6)))
    spd = (q * np.linspace(1.0, 10.0, 6)) @ np.swapaxes(q, 1, 2)
    xs, ok = jax.vmap(spd_solve)(jnp.asarray(spd), jnp.asarray(b))
    assert np.all(ok)
    ref = np.linalg.solve(spd, b[..., None])[..., 0]
    # normwise: condition number 10, so errors of ~10 ulps of |x|
    np.testing.assert_allclose(xs, ref, rtol=0, atol=1e-14 * np.abs(ref).max())
