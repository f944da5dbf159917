import math

import numpy as np
import pytest
import yaml

import cdpr_jax as cj
from tests.helpers import ROBOTS


@pytest.mark.parametrize(
    "name", ["cogiro", "cogiro_paper", "ipanema3", "nist_robocrane", "ipanema1"]
)
def test_shipped_robot_files_load(name):
    robot = cj.load_robot(ROBOTS / f"{name}.yaml")
    m = robot.n_cables
    assert robot.exit_points.shape == (m, 3) and robot.platform_points.shape == (m, 3)
    assert np.all(np.asarray(robot.stiffness) > 0) and float(robot.mass) > 0


def test_paper_variant_is_separate_from_the_real_platform():
    real = cj.load_robot(ROBOTS / "cogiro.yaml")
    paper = cj.load_robot(ROBOTS / "cogiro_paper.yaml")
    assert float(real.mass) == pytest.approx(91.058)
    assert float(paper.mass * paper.gravity) == pytest.approx(1.0)
    assert np.all(np.asarray(paper.stiffness) == 1000.0)
    np.testing.assert_array_equal(real.exit_points, paper.exit_points)
    assert math.isinf(float(paper.tension_max[0]))


def _write(tmp_path, data):
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _base():
    data = yaml.safe_load((ROBOTS / "cogiro_paper.yaml").read_text())
    data["tension_max"] = 10.0
    return data


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"stiffness": -5.0}, "stiffness"),
        ({"mass": 0.0}, "mass"),
        ({"platform_points": [[0, 0, 0]] * 7}, "platform_points"),
        ({"exit_points": [[0, 0]] * 8}, "exit_points"),
        ({"centre_of_mass": [0, 0]}, "centre_of_mass"),
        ({"stiffness": [1000.0] * 7}, "stiffness"),
        ({"tension_min": -1.0}, "tension_min"),
        ({"tension_max": 0.0}, "tension_max"),
        ({"colour": "red"}, "colour"),
        ({"mass": "heavy"}, "mass"),
    ],
)
def test_bad_robot_file_names_the_field(tmp_path, change, field):
    data = {**_base(), **change}
    path = _write(tmp_path, data)
    with pytest.raises(cj.RobotFileError, match=field) as info:
        cj.load_robot(path)
    assert str(path) in str(info.value)


def test_missing_field_and_bad_yaml(tmp_path):
    data = _base()
    del data["stiffness"]
    with pytest.raises(cj.RobotFileError, match="missing.*stiffness"):
        cj.load_robot(_write(tmp_path, data))
    bad = tmp_path / "bad.yaml"
    bad.write_text("exit_points: [1, 2\n")
    with pytest.raises(cj.RobotFileError, match="not valid YAML"):
        cj.load_robot(bad)
    with pytest.raises(cj.RobotFileError, match="cannot read"):
        cj.load_robot(tmp_path / "absent.yaml")


def test_robot_from_arrays_defaults_and_pytree():
    import jax

    a = np.array([[-1.0, -1, 2], [1, -1, 2], [1, 1, 2], [-1, 1, 2]])
    robot = cj.Robot(a, np.zeros((4, 3)) + [0, 0, 0.1], mass=2.0, stiffness=500.0)
    np.testing.assert_array_equal(robot.centre_of_mass, np.zeros(3))
    assert float(robot.gravity) == 9.81
    leaves, tree = jax.tree_util.tree_flatten(robot)
    again = jax.tree_util.tree_unflatten(tree, leaves)
    assert again.name == robot.name and again.n_cables == 4


def test_a_shipped_robots_name_is_read_through_its_path():
    """load_robot takes a file; a bare name says how to read the shipped robot of that
    name (experiments.robot_path), which gives the same robot as its file."""
    import experiments
    from cdpr_jax.physics.robot import RobotFileError

    with pytest.raises(RobotFileError, match=r"experiments\.robot_path\('nist_robocrane'\)"):
        cj.load_robot("nist_robocrane")
    robot = cj.load_robot(experiments.robot_path("nist_robocrane"))
    assert robot.n_cables == 6 and robot.name == cj.load_robot(ROBOTS / "nist_robocrane.yaml").name
