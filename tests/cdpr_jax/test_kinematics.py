import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import cdpr_jax as cj
from tests.helpers import ROBOTS


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.3, 2.0, np.pi - 1e-7, np.pi])
def test_rotation_vector_round_trip(rng, angle):
    axis = rng.normal(size=3)
    r = angle * axis / np.linalg.norm(axis)
    mat = np.array(cj.rotation_from_vector(jnp.asarray(r)))
    np.testing.assert_allclose(mat, Rotation.from_rotvec(r).as_matrix(), atol=1e-14)
    back = np.array(cj.rotation_to_vector(jnp.asarray(mat)))
    np.testing.assert_allclose(
        Rotation.from_rotvec(back).as_matrix(), mat, atol=1e-7 if angle > 3 else 1e-13
    )


def test_wrench_matrix_columns_are_unit_force_and_moment():
    robot = cj.load_robot(ROBOTS / "cogiro.yaml")
    pose = cj.make_pose([0.3, -0.2, 2.1], cj.rotation_from_vector(jnp.array([0.05, -0.02, 0.1])))
    w = np.asarray(cj.wrench_matrix(robot, pose))
    b_world = (
        np.asarray(pose.position) + np.asarray(robot.platform_points) @ np.asarray(pose.rotation).T
    )
    d = np.asarray(robot.exit_points) - b_world
    rho = np.linalg.norm(d, axis=1)
    np.testing.assert_allclose(np.asarray(cj.inverse_kinematics(robot, pose)), rho, rtol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(w[:3], axis=0), 1.0, rtol=1e-14)
    lever = b_world - np.asarray(pose.position)
    np.testing.assert_allclose(w[3:].T, np.cross(lever, d / rho[:, None]), atol=1e-14)


def test_kinematics_vmaps_over_poses():
    robot = cj.load_robot(ROBOTS / "cogiro_paper.yaml")
    pos = jnp.stack([jnp.array([0.0, 0.0, 2.0]), jnp.array([0.5, 0.0, 2.0])])
    poses = cj.Pose(pos, jnp.broadcast_to(jnp.eye(3), (2, 3, 3)))
    rho = jax.vmap(cj.inverse_kinematics, in_axes=(None, 0))(robot, poses)
    assert rho.shape == (2, 8)
    np.testing.assert_allclose(rho[0], cj.inverse_kinematics(robot, cj.make_pose(pos[0])))
