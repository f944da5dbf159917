"""How to add a robot: one YAML file, named by a study config; nothing in the code changes.

A newcomer's robot: a suspended 8-cable robot in a 6 m x 4 m x 3 m frame (exit points at the
top corners, two cables per corner crossing to the platform's opposite edges), with a 2 kg
platform. The file sits beside the study config and the config names it by path; a robot
meant to ship with the tool goes into configs/robots/ and is then named without the path.
"""

import textwrap

import jax
import numpy as np
from typer.testing import CliRunner

import cdpr_jax as cj
from experiments.cli import app

ROBOT = """\
name: frame 6 x 4 x 3
exit_points:            # m, world frame: two exits near each top corner
  - [-3.0, -2.0, 3.0]
  - [-2.9, -2.0, 3.0]
  - [ 2.9, -2.0, 3.0]
  - [ 3.0, -2.0, 3.0]
  - [ 3.0,  2.0, 3.0]
  - [ 2.9,  2.0, 3.0]
  - [-2.9,  2.0, 3.0]
  - [-3.0,  2.0, 3.0]
platform_points:        # m, platform frame: the corners of a 0.4 x 0.3 x 0.2 box
  - [ 0.2,  0.15, 0.2]
  - [ 0.2, -0.15, 0.0]
  - [-0.2,  0.15, 0.0]
  - [-0.2, -0.15, 0.2]
  - [-0.2,  0.15, 0.2]
  - [-0.2, -0.15, 0.0]
  - [ 0.2,  0.15, 0.0]
  - [ 0.2, -0.15, 0.2]
mass: 2.0               # kg
centre_of_mass: [0.0, 0.0, 0.1]
gravity: 9.81
stiffness: 5000.0       # N/m
tension_min: 0.0
tension_max: .inf
"""

STUDY = """\
robot: frame.yaml
trajectory: {kind: circle, centre: [0.0, 0.0, 1.5], radius: 0.3, period: 20.0, time_law: quintic}
controller: {dt1: 0.005, dt2: 0.001, duration: 0.05}
"""


def test_a_new_robot_file_is_validated_and_its_statics_hold(tmp_path):
    (tmp_path / "frame.yaml").write_text(ROBOT)
    study = tmp_path / "study.yaml"
    study.write_text(STUDY)
    # the CLI checks the file (values, geometry, start-pose stability) and the trajectory
    # (admissible tensions at every pose) before any simulation
    result = CliRunner().invoke(app, ["validate", str(study)])
    assert result.exit_code == 0, result.output

    robot = cj.load_robot(tmp_path / "frame.yaml")
    assert robot.n_cables == 8
    # an equilibrium of the new robot: rest lengths that hold the platform at a pose with the
    # optimal tensions, then the forward kinematics from a pose 5 mm and 0.01 rad away finds
    # that pose again, with the gravity wrench balanced by the cable tensions
    pose = cj.make_pose([0.1, -0.1, 1.4])
    sol = cj.optimal_tensions(robot, pose, 1.0, np.inf)
    assert bool(sol.feasible)
    l0 = cj.rest_length_command(robot, pose, sol.tensions, robot.stiffness)
    start = cj.make_pose([0.105, -0.1, 1.4], cj.rotation_from_vector(np.array([0.01, 0, 0])))
    eq = jax.jit(cj.solve_equilibrium)(robot, l0, start)
    assert bool(eq.converged)
    np.testing.assert_allclose(eq.position, pose.position, atol=1e-9)
    np.testing.assert_allclose(eq.rotation, pose.rotation, atol=1e-9)
    found = cj.make_pose(eq.position, eq.rotation)
    wrench = cj.wrench_matrix(robot, found) @ eq.tensions
    np.testing.assert_allclose(wrench, -cj.gravity_wrench(robot, found), atol=1e-8)


def test_a_bad_robot_file_is_refused_at_its_line(tmp_path):
    (tmp_path / "frame.yaml").write_text(ROBOT.replace("mass: 2.0", "mass: -2.0"))
    study = tmp_path / "study.yaml"
    study.write_text(textwrap.dedent(STUDY))
    result = CliRunner().invoke(app, ["validate", str(study)])
    assert result.exit_code != 0
    line = ROBOT.splitlines().index("mass: 2.0               # kg") + 1
    assert f"frame.yaml:{line}: mass" in result.output
