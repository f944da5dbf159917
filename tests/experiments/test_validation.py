"""`validate` rejects before a run everything the run would reject: infinities and NaN,
robot files at their own lines, duplicate keys, degenerate robots, robots of fewer than 6
cables, start poses without admissible tensions or a stable equilibrium; every error of every
file at once."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest
from typer.testing import CliRunner

from experiments import load_config
from experiments._config import robot_of
from experiments._shipped import robot_file
from experiments.cli import app

from .test_config import GOOD, errors, write

runner = CliRunner()

ROBOT = """\
name: test robot
exit_points:
  - [-7.1775, -5.4361, 5.3911]
  - [-7.4594, -5.1504, 5.3999]
  - [-7.3911,  5.1940, 5.3976]
  - [-7.1026,  5.4753, 5.4094]
  - [ 7.2398,  5.3759, 5.4093]
  - [ 7.5208,  5.0851, 5.4200]
  - [ 7.4461, -5.2539, 5.3874]
  - [ 7.1608, -5.5342, 5.3973]
platform_points:
  - [ 0.5032, -0.4928,  0.0]
  - [-0.5097,  0.3508,  0.9976]
  - [-0.5032, -0.2700,  0.0]
  - [ 0.4960,  0.3561,  0.9996]
  - [-0.5032,  0.4928,  0.0]
  - [ 0.4998, -0.3404,  0.9991]
  - [ 0.5021,  0.2750, -0.0007]
  - [-0.5045, -0.3463,  0.9976]
mass: 0.10193679918450561
centre_of_mass: [0.0, 0.0, 0.0]
gravity: 9.81
stiffness: 1000.0
tension_min: 0.0
tension_max: .inf
"""


def study_with_robot(tmp_path, robot_text, study=GOOD):
    (tmp_path / "robot.yaml").write_text(robot_text)
    return write(tmp_path, study.replace("robot: cogiro_paper", "robot: robot.yaml"))


def robot_lines(text, key):
    """1-based line of the first line of ``text`` that starts with ``key``."""
    return next(i for i, line in enumerate(text.splitlines(), 1) if line.startswith(key))


def test_the_robot_file_as_written_is_valid(tmp_path):
    config = load_config(study_with_robot(tmp_path, ROBOT), workspace=False)
    assert robot_file(config) == (tmp_path / "robot.yaml").resolve()
    robot = robot_of(config)
    assert robot.n_cables == 8
    assert float(robot.mass) == 0.10193679918450561
    np.testing.assert_array_equal(np.asarray(robot.exit_points)[2], [-7.3911, 5.1940, 5.3976])


@pytest.mark.parametrize(
    ("field", "old", "new", "message"),
    [
        ("mass", "mass: 0.10193679918450561", "mass: -1.0", "greater than 0"),
        ("stiffness", "stiffness: 1000.0", "stiffness: .nan", "finite"),
        ("centre_of_mass", "centre_of_mass: [0.0, 0.0, 0.0]", "centre_of_mass: [0, .nan, 0]", ""),
        ("colour", "gravity: 9.81", "gravity: 9.81\ncolour: red", "unknown key"),
    ],
)
def test_robot_file_errors_at_the_robot_files_line(tmp_path, field, old, new, message):
    # --no-workspace too: the robot is checked without JAX
    bad = ROBOT.replace(old, new)
    path = study_with_robot(tmp_path, bad)
    (issue,) = errors(path, workspace=False).issues
    assert issue.file == str((tmp_path / "robot.yaml").resolve())
    assert issue.path.split(".")[0] == field
    assert issue.line == robot_lines(bad, field)
    assert message in issue.message


def test_robot_point_counts_must_match(tmp_path):
    bad = ROBOT.replace("  - [-0.5045, -0.3463,  0.9976]\n", "")
    (issue,) = errors(study_with_robot(tmp_path, bad)).issues
    assert issue.path == "platform_points" and issue.line == robot_lines(bad, "platform_points")
    assert "7 platform_points for 8 exit_points" in issue.message


def test_inline_override_errors_at_the_studys_line(tmp_path):
    (tmp_path / "robot.yaml").write_text(ROBOT)
    text = GOOD.replace("robot: cogiro_paper", "robot:\n  file: robot.yaml\n  stiffness: [1, 2]")
    path = write(tmp_path, text)
    (issue,) = errors(path).issues
    assert (issue.file, issue.line, issue.path) == (str(path), 3, "robot.stiffness")
    assert "2 values for a robot of 8 cables" in issue.message


def test_schema_errors_do_not_hide_robot_errors(tmp_path):
    bad = ROBOT.replace("mass: 0.10193679918450561", "mass: -1.0")
    study = GOOD.replace("dt2: 0.001", "dt2: 0.003") + "montecarlo: {samples: 0}\n"
    e = errors(study_with_robot(tmp_path, bad, study))
    assert {i.path for i in e.issues} == {"mass", "controller.dt2", "montecarlo.samples"}


def test_schema_errors_do_not_hide_workspace_errors(tmp_path):
    text = GOOD.replace("radius: 1.0", "radius: 9.0") + "montecarlo: {samples: 0}\n"
    e = errors(write(tmp_path, text), workspace=True)
    by_path = {i.path: i.message for i in e.issues}
    assert set(by_path) == {"trajectory", "montecarlo.samples"}
    assert "static workspace" in by_path["trajectory"]


def test_duplicate_keys_are_errors(tmp_path):
    path = write(tmp_path, GOOD.replace("  radius: 1.0\n", "  radius: 1.0\n  radius: 2.0\n"))
    (issue,) = errors(path).issues
    assert (issue.line, issue.path) == (6, "trajectory.radius")
    assert "duplicate key (first at line 5)" in issue.message
    bad = ROBOT.replace("gravity: 9.81", "gravity: 9.81\nmass: 3.0")
    (issue,) = errors(study_with_robot(tmp_path, bad)).issues
    assert issue.path == "mass" and "duplicate key" in issue.message


@pytest.mark.parametrize(
    ("old", "new", "path", "line"),
    [
        ("period: 10.0", "period: .inf", "trajectory.period", 6),
        ("dt1: 0.005", "dt1: .inf", "controller.dt1", 9),
        ("duration: 0.05", "duration: .inf", "controller.duration", 11),
        ("radius: 1.0", "radius: .nan", "trajectory.radius", 5),
    ],
)
def test_infinities_and_nan_are_errors_with_their_line(tmp_path, old, new, path, line):
    (issue,) = errors(write(tmp_path, GOOD.replace(old, new))).issues
    assert (issue.path, issue.line) == (path, line)
    assert "finite" in issue.message


def test_uncertainty_and_montecarlo_ranges(tmp_path):
    text = GOOD.replace(
        "  stiffness: {kind: nominal}\n",
        "  stiffness: {kind: uniform_pct, fraction: .inf}\n"
        "  measurement_error: {distribution: uniform, low: .nan, high: 0.1, unit: mm}\n",
    ) + ("montecarlo: {samples: 4, chunk_steps: 7}\n")
    e = errors(write(tmp_path, text))
    by_path = {i.path: i for i in e.issues}
    assert set(by_path) == {
        "uncertainty.stiffness.fraction",
        "uncertainty.measurement_error.low",
        "montecarlo.chunk_steps",
    }
    assert by_path["montecarlo.chunk_steps"].line == 15
    assert "multiple of band_stride = 10" in by_path["montecarlo.chunk_steps"].message


def test_robot_of_three_cables_is_refused(tmp_path):
    lines = ROBOT.splitlines(keepends=True)
    three = "".join(lines[:5] + lines[10:14] + lines[19:])
    (issue,) = errors(study_with_robot(tmp_path, three)).issues
    assert issue.path == "exit_points" and issue.line == 2
    assert "3 cable(s)" in issue.message and "at least 6" in issue.message


def test_coincident_and_collinear_platform_points_are_refused(tmp_path):
    head, tail = ROBOT.split("platform_points:\n")
    rest = "mass:" + tail.split("\nmass:", 1)[1]
    point = "  - [0.1, 0.0, 0.0]\n"
    same = f"{head}platform_points:\n{point * 8}{rest}"
    (issue,) = errors(study_with_robot(tmp_path, same)).issues
    assert issue.path == "platform_points" and "all coincide" in issue.message
    line = "".join(f"  - [{0.1 * i}, 0.0, 0.0]\n" for i in range(8))
    (issue,) = errors(study_with_robot(tmp_path, f"{head}platform_points:\n{line}{rest}")).issues
    assert issue.path == "platform_points" and "collinear" in issue.message


def test_paired_attachment_points_are_not_degenerate(tmp_path):
    # NIST RoboCrane: cables in pairs from three exit points to three platform points
    config = load_config(
        write(tmp_path, GOOD.replace("cogiro_paper", "nist_robocrane")), workspace=False
    )
    exits = np.asarray(robot_of(config).exit_points)
    assert exits.shape == (6, 3)
    assert len(np.unique(exits.round(9), axis=0)) == 3  # the pairs share their exit points


def test_start_pose_far_outside_the_workspace(tmp_path):
    text = GOOD + (
        "  initial_pose_error: {distribution: uniform, position: 100.0}\n"
        "montecarlo: {samples: 6, chunk_steps: 20}\n"
    )
    (issue,) = errors(write(tmp_path, text), workspace=True).issues
    assert (issue.path, issue.line) == ("uncertainty.initial_pose_error.position", 14)
    assert "of 6 samples would start outside the static workspace" in issue.message


def test_start_pose_without_stable_equilibrium(tmp_path):
    # a top-heavy platform (100 kg, its centre of mass 3 m above the attachment frame) on
    # cables of 1000 N/m: the commanded rest lengths hold it at the start pose, unstably
    heavy = GOOD.replace(
        "robot: cogiro_paper",
        "robot:\n  file: cogiro_paper\n  mass: 100.0\n  centre_of_mass: [0.0, 0.0, 3.0]",
    )
    (issue,) = errors(write(tmp_path, heavy), workspace=True).issues
    assert issue.path == "trajectory" and "no stable equilibrium" in issue.message
    load_config(write(tmp_path, heavy.replace("3.0]", "0.0]"), "ok.yaml"), workspace=True)


def test_validate_reports_every_file_and_goes_on_after_a_broken_one(tmp_path):
    inf = write(tmp_path, GOOD.replace("period: 10.0", "period: .inf"), "inf.yaml")
    bad_robot = ROBOT.replace("mass: 0.10193679918450561", "mass: -1.0")
    robot = study_with_robot(tmp_path, bad_robot)
    good = write(tmp_path, GOOD, "good.yaml")
    result = runner.invoke(app, ["validate", str(inf), str(robot), str(good), "--no-workspace"])
    assert result.exit_code == 2
    assert f"{inf}:6: trajectory.period" in result.output
    assert f"robot.yaml:{robot_lines(bad_robot, 'mass')}: mass" in result.output
    assert f"{good}: ok" in result.output
    assert "Traceback" not in result.output


def test_study_too_large_for_memory_is_refused_at_validate(tmp_path, monkeypatch):
    import experiments._estimate as est

    monkeypatch.setattr(est, "machine_memory", lambda: (16 * 2**30, 8 * 2**30))
    text = GOOD.replace("duration: 0.05", "duration: 60.0") + textwrap.dedent("""\
        montecarlo: {samples: 10000000}
        """)
    (issue,) = errors(write(tmp_path, text)).issues
    assert issue.path == "montecarlo.samples" and issue.line == 14
    assert "GiB of memory, more than this machine's 16 GiB" in issue.message
    fewer = text.replace("10000000", "1000")
    load_config(write(tmp_path, fewer, "fewer.yaml"), workspace=False)
