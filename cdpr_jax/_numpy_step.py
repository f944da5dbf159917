"""The same two-loop inner step in NumPy, for the benchmark baselines only.

Proportional law with l0m held per high-level period, the closed-form actuator, and the FK by
a fixed number of Newton iterations with the analytic stiffness matrix: the algorithm of the
JAX kernel, batched over a leading sample axis (S may be 1 for the per-sample loop).
"""

from __future__ import annotations

import numpy as np


def _skew(v):
    z = np.zeros_like(v[..., 0])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], -1),
            np.stack([v[..., 2], z, -v[..., 0]], -1),
            np.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def _expm(w):
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    k = _skew(w)
    th_safe = np.where(th < 1e-12, 1.0, th)
    a = np.where(th < 1e-12, 1.0, np.sin(th_safe) / th_safe)
    b = np.where(th < 1e-12, 0.5, (1 - np.cos(th_safe)) / th_safe**2)
    return np.eye(3) + a * k + b * (k @ k)


def terms(a_pts, b_pts, mass_g, l0, k, p, rot):
    """Residual (S, 6) and stiffness matrix (S, 6, 6) for a batch (centre of mass at p)."""
    lever = np.einsum("sij,mj->smi", rot, b_pts)
    d = a_pts[None] - p[:, None, :] - lever
    rho = np.linalg.norm(d, axis=-1)
    taut = rho > l0
    tau = np.where(taut, k * (rho - l0), 0.0)
    beta = tau / rho
    alpha = np.where(taut, k * l0 / rho**3, 0.0)
    f = beta[..., None] * d
    w = np.array([0.0, 0.0, -mass_g])
    res = np.concatenate([f.sum(1) + w, np.cross(lever, f).sum(1)], axis=1)
    eye = np.eye(3)
    ad = alpha[..., None] * d
    h_pp = beta.sum(1)[:, None, None] * eye + np.einsum("smi,smj->sij", d, ad)
    rxd = np.cross(lever, d)
    h_pt = _skew(-np.einsum("sm,smi->si", beta, lever)) + np.einsum("smi,smj->sij", ad, rxd)
    h_tt = (
        -np.einsum("smi,smj->sij", lever, beta[..., None] * lever)
        + (beta * (lever**2).sum(-1)).sum(1)[:, None, None] * eye
        + np.einsum("smi,smj->sij", rxd, alpha[..., None] * rxd)
        - np.einsum("smi,smj->sij", lever, f)
        + (f * lever).sum((1, 2))[:, None, None] * eye
    )
    h = np.concatenate(
        [np.concatenate([h_pp, h_pt], 2), np.concatenate([np.swapaxes(h_pt, 1, 2), h_tt], 2)], 1
    )
    return res, 0.5 * (h + np.swapaxes(h, 1, 2)), tau


def inner_step(robot_np, state, l0c, k, gain, u, dt2, new_cmd, n_newton):
    """One inner period for a batch; state = (p, rot, l0, v, l0m); n_newton fixed Newton
    iterations (the JAX kernel's `newton_iterations`)."""
    a_pts, b_pts, mass_g = robot_np
    p, rot, l0, v, l0m = state
    l0m = np.where(new_cmd, l0, l0m)
    order = gain * (l0c - l0m)
    x = dt2 / u
    g = -np.expm1(-x)
    l0_new = l0 + u * (v * g + order * (x - g))
    v_new = v * np.exp(-x) + order * g
    for _ in range(n_newton):
        res, h, _ = terms(a_pts, b_pts, mass_g, l0_new, k, p, rot)
        dx = np.linalg.solve(h, res[..., None])[..., 0]
        p = p + dx[:, :3]
        rot = _expm(dx[:, 3:]) @ rot
    res, _, tau = terms(a_pts, b_pts, mass_g, l0_new, k, p, rot)
    return (p, rot, l0_new, v_new, l0m), tau
