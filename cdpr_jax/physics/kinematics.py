"""Poses, inverse kinematics, unit vectors and the wrench matrix.

Pose representation: position p (3,) m and rotation matrix R (3, 3) (world <- platform).
Newton updates are world-frame rotation-vector increments, R <- exp([dtheta]x) R, so the
update never passes through an orientation singularity (there is none in this chart near
dtheta = 0, whatever R is). Rotation vectors are only used for input and output.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from cdpr_jax.physics.robot import Robot

__all__ = [
    "Pose",
    "make_pose",
    "skew",
    "rotation_from_vector",
    "rotation_to_vector",
    "attachment_points",
    "cable_vectors",
    "inverse_kinematics",
    "unit_vectors",
    "wrench_matrix",
    "gravity_wrench",
]


class Pose(NamedTuple):
    """Platform pose: `position` (3,) m, `rotation` (3, 3) world <- platform."""

    position: jnp.ndarray
    rotation: jnp.ndarray


def make_pose(position, rotation=None) -> Pose:
    """Pose from plain arrays; `rotation` is a 3x3 matrix (identity when omitted).

    >>> make_pose([0.0, 0.0, 2.0]).position.shape
    (3,)
    """
    p = jnp.asarray(position, dtype=jnp.float64)
    r = jnp.eye(3) if rotation is None else jnp.asarray(rotation, dtype=jnp.float64)
    if p.shape[-1:] != (3,) or r.shape[-2:] != (3, 3):
        raise ValueError(f"make_pose: position (3,) and rotation (3, 3), got {p.shape}, {r.shape}")
    return Pose(p, r)


def skew(v, xp=jnp):
    """[v]x, the (..., 3, 3) cross-product matrices of v (..., 3); `xp`: the array namespace
    (jax.numpy, or numpy for host-side code such as the trajectories)."""
    z = xp.zeros_like(v[..., 0])
    return xp.stack(
        [
            xp.stack([z, -v[..., 2], v[..., 1]], -1),
            xp.stack([v[..., 2], z, -v[..., 0]], -1),
            xp.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def rotation_from_vector(r):
    """exp([r]x): rotation matrix of the rotation vector r (3,) (axis * angle, rad)."""
    theta2 = jnp.sum(r * r, axis=-1)
    small = theta2 < 1e-12
    t2 = jnp.where(small, 1.0, theta2)
    theta = jnp.sqrt(t2)
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / t2)
    k = skew(r)
    eye = jnp.broadcast_to(jnp.eye(3), k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def rotation_to_vector(rot):
    """Rotation vector (3,) of a rotation matrix (angle in [0, pi])."""
    tr = jnp.trace(rot, axis1=-2, axis2=-1)
    cos = jnp.clip((tr - 1.0) / 2.0, -1.0, 1.0)
    theta = jnp.arccos(cos)
    w = jnp.stack(
        [
            rot[..., 2, 1] - rot[..., 1, 2],
            rot[..., 0, 2] - rot[..., 2, 0],
            rot[..., 1, 0] - rot[..., 0, 1],
        ],
        -1,
    )
    sin = jnp.sin(theta)
    small = theta < 1e-6
    near_pi = theta > jnp.pi - 1e-4
    scale = jnp.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * jnp.where(small, 1.0, sin)))
    generic = scale[..., None] * w
    # Near pi: axis from the diagonal of (R + I)/2 = a a^T.
    s = (rot + jnp.eye(3)) / 2.0
    diag = jnp.sqrt(jnp.clip(jnp.diagonal(s, axis1=-2, axis2=-1), 0.0, None))
    i = jnp.argmax(diag, axis=-1)
    col = jnp.einsum("...ij,...j->...i", s, jax.nn.one_hot(i, 3, dtype=s.dtype))
    axis = col / jnp.linalg.norm(col, axis=-1, keepdims=True)
    sign = jnp.where(jnp.sum(axis * w, axis=-1) < 0, -1.0, 1.0)
    return jnp.where(near_pi[..., None], (sign * theta)[..., None] * axis, generic)


def attachment_points(robot: Robot, pose: Pose):
    """World attachment points B_i = p + R b_i, (m, 3) m, and the lever arms R b_i."""
    lever = pose.rotation @ robot.platform_points.T  # (3, m)
    lever = lever.T
    return pose.position[None, :] + lever, lever


def cable_vectors(robot: Robot, pose: Pose):
    """A_i - B_i (m, 3) m, cable lengths rho (m,) m and lever arms R b_i (m, 3) m."""
    b_world, lever = attachment_points(robot, pose)
    d = robot.exit_points - b_world
    return d, jnp.linalg.norm(d, axis=-1), lever


def inverse_kinematics(robot: Robot, pose: Pose):
    """Cable lengths rho_i = |A_i - B_i|, (m,) m."""
    return cable_vectors(robot, pose)[1]


def unit_vectors(robot: Robot, pose: Pose):
    """Unit vectors u_i = (A_i - B_i) / rho_i along the cables, platform to base, (m, 3)."""
    d, rho, _ = cable_vectors(robot, pose)
    return d / rho[:, None]


def wrench_matrix(robot: Robot, pose: Pose):
    """Wrench matrix W (6, m): column i is (u_i, (R b_i) x u_i); W tau is the cable wrench.

    Moments are taken about the platform origin p.
    """
    d, rho, lever = cable_vectors(robot, pose)
    u = d / rho[:, None]
    return jnp.concatenate([u.T, jnp.cross(lever, u).T], axis=0)


def gravity_wrench(robot: Robot, pose: Pose):
    """Gravity wrench (6,) about p: force (0, 0, -m g) at the centre of mass R c."""
    w = robot.weight
    return jnp.concatenate([w, jnp.cross(pose.rotation @ robot.centre_of_mass, w)])
