"""Config validation: every kind of error names the file, the line and the field path."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from experiments import ConfigError, load_config

GOOD = """\
robot: cogiro_paper
trajectory:
  kind: circle
  centre: [0.0, 0.0, 2.0]
  radius: 1.0
  period: 10.0
  time_law: quintic
controller:
  dt1: 0.005
  dt2: 0.001
  duration: 0.05
uncertainty:
  stiffness: {kind: nominal}
"""


def write(tmp_path, text, name="study.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def errors(path, workspace=False):
    with pytest.raises(ConfigError) as info:
        load_config(path, workspace=workspace)
    return info.value


def test_good_config_defaults(tmp_path):
    c = load_config(write(tmp_path, GOOD), workspace=False)
    assert c.duration == 0.05
    assert c.controller.law == "proportional"
    assert c.montecarlo is None and c.sweep is None
    assert c.flags.near_slack_tension == 1e-3


def test_unknown_key(tmp_path):
    path = write(tmp_path, GOOD.replace("  radius: 1.0\n", "  radius: 1.0\n  colour: red\n"))
    e = errors(path)
    assert len(e.issues) == 1
    assert f"{path}:6: trajectory.colour: unknown key" in str(e)


def test_wrong_type(tmp_path):
    path = write(tmp_path, GOOD.replace("duration: 0.05", "duration: soon"))
    (issue,) = errors(path).issues
    assert (issue.line, issue.path) == (11, "controller.duration")
    assert "valid number" in issue.message and "'soon'" in issue.message


def test_negative_stiffness(tmp_path):
    text = GOOD.replace("robot: cogiro_paper", "robot:\n  file: cogiro_paper\n  stiffness: -5")
    path = write(tmp_path, text)
    (issue,) = errors(path).issues
    assert (issue.file, issue.line, issue.path) == (str(path), 3, "robot.stiffness")
    assert "> 0" in issue.message


def test_negative_fixed_stiffness_value(tmp_path):
    text = GOOD.replace("{kind: nominal}", "{kind: fixed, values: [1, 1, 1, 1, 1, 1, 1, -1]}")
    (issue,) = errors(write(tmp_path, text)).issues
    assert issue.path == "uncertainty.stiffness.values" and issue.line == 13


def test_dt2_not_dividing_dt1(tmp_path):
    path = write(tmp_path, GOOD.replace("dt2: 0.001", "dt2: 0.003"))
    (issue,) = errors(path).issues
    assert str(issue) == f"{path}:10: controller.dt2: dt2 = 0.003 s does not divide dt1 = 0.005 s"


def test_duration_not_multiple_of_dt1(tmp_path):
    (issue,) = errors(write(tmp_path, GOOD.replace("duration: 0.05", "duration: 0.052"))).issues
    assert issue.path == "controller.duration" and "multiple of dt1" in issue.message


def test_malformed_yaml(tmp_path):
    path = write(tmp_path, GOOD.replace("  radius: 1.0", "  radius: [1.0"))
    (issue,) = errors(path).issues
    assert issue.file == str(path) and issue.line is not None
    assert "malformed YAML" in issue.message


def test_missing_unit_of_measurement_error(tmp_path):
    text = GOOD + "  measurement_error: {distribution: uniform, low: 0, high: 0.1}\n"
    (issue,) = errors(write(tmp_path, text)).issues
    assert issue.path == "uncertainty.measurement_error" and "unit" in issue.message


def test_several_errors_at_once(tmp_path):
    text = (
        GOOD.replace("  radius: 1.0\n", "  radius: -1.0\n  colour: red\n")
        + "montecarlo:\n  samples: 0\nflags:\n  bogus: 1\n"
    )
    e = errors(write(tmp_path, text))
    paths = {i.path for i in e.issues}
    assert {"trajectory.radius", "trajectory.colour", "montecarlo.samples", "flags.bogus"} <= paths
    assert str(e).startswith(f"{len(e.issues)} error(s) in ")


def test_unknown_robot_file_and_top_level_key(tmp_path):
    text = GOOD.replace("robot: cogiro_paper", "robot: nope") + "extra_block: 1\n"
    e = errors(write(tmp_path, text))
    assert {i.path for i in e.issues} == {"robot", "extra_block"}
    assert "not found" in str(e)


def test_trajectory_outside_workspace(tmp_path):
    path = write(tmp_path, GOOD.replace("radius: 1.0", "radius: 9.0"))
    (issue,) = errors(path, workspace=True).issues
    assert issue.path == "trajectory" and issue.line == 2
    assert "static workspace" in issue.message and "t = 0 s" in issue.message
    assert "position [9.0, 0.0, 2.0] m" in issue.message


def test_sweep_errors_name_the_sweep_entry(tmp_path):
    text = GOOD + "sweep:\n  grid:\n    controller.dt2: [0.001, 0.003]\n    controller.nope: [1]\n"
    (issue,) = errors(write(tmp_path, text)).issues
    assert issue.path == "sweep.grid.controller.nope" and issue.line == 17
    text = GOOD + "sweep:\n  grid:\n    controller.dt2: [0.001, 0.003]\n"
    (issue,) = errors(write(tmp_path, text)).issues
    assert issue.path == "sweep.grid.controller.dt2" and issue.line == 16
    assert "p001_dt2=0.003" in issue.message and "does not divide" in issue.message


def test_shipped_configs_are_valid():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "configs"
    files = sorted(root.glob("*.yaml"))
    assert len(files) >= 8
    for f in files:
        load_config(f, workspace=False)


def test_initial_pose_error(tmp_path):
    text = (
        GOOD + "  initial_pose_error: {distribution: uniform, position: 0.01, orientation: 0.002}\n"
    )
    c = load_config(write(tmp_path, text), workspace=False)
    pe = c.uncertainty.initial_pose_error
    assert (pe.distribution, pe.position, pe.orientation) == ("uniform", 0.01, 0.002)
    bad = GOOD + "  initial_pose_error: {distribution: uniform, position: -0.01}\n"
    path = write(tmp_path, bad, "bad.yaml")
    (issue,) = errors(path).issues
    assert issue.path == "uncertainty.initial_pose_error.position"
    assert issue.line == 14


def _python(code: str) -> subprocess.CompletedProcess:
    """Run `code` in a fresh interpreter from the repository root."""
    root = Path(__file__).resolve().parents[2]
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_importing_experiments_imports_no_jax():
    done = _python("""\
        import sys
        import experiments, experiments.cli, cdpr_jax.settings
        assert "jax" not in sys.modules, sorted(m for m in sys.modules if "jax" in m)
        """)
    assert done.returncode == 0, done.stderr


def test_controller_fields_are_the_settings_options():
    from cdpr_jax.settings import OPTIONS, ControllerSettings
    from experiments import StudyConfig

    fields = StudyConfig.model_fields["controller"].annotation.model_fields
    assert set(fields) == {*OPTIONS, "proportional_gain", "velocity_gain"}
    defaults = ControllerSettings().options()
    for name in OPTIONS:
        if name != "duration":  # a study's default: the trajectory's duration
            assert fields[name].default == defaults[name], name


def test_an_option_added_to_a_settings_dataclass_is_a_yaml_option(tmp_path):
    # cdpr_jax/settings.py with one more solver option (and a check of the group that uses
    # it), the schema untouched: a study takes the option with its default, its bound and the
    # group's check reported at the option's YAML line, and the settings built carry it
    source = (Path(__file__).resolve().parents[2] / "cdpr_jax" / "settings.py").read_text()
    anchor = "    jump_pieces: int = option(4, ge=1)\n"
    assert anchor in source
    patched = tmp_path / "settings.py"
    patched.write_text(
        source.replace(anchor, anchor + "    line_search: float = option(0.01, gt=0)\n")
        + textwrap.dedent("""
            _checks = SolverOptions.__post_init__


            def _line_search_check(self):
                _checks(self)
                if self.line_search > self.branch_radius:
                    limit = self.branch_radius
                    raise ValueError(f"line_search: must not exceed branch_radius = {limit}")


            SolverOptions.__post_init__ = _line_search_check
            """)
    )
    line = "  duration: 0.05\n"
    plain = write(tmp_path, GOOD, "plain.yaml")
    studies = {
        value: write(tmp_path, GOOD.replace(line, f"{line}  line_search: {value}\n"), f"{i}.yaml")
        for i, value in enumerate(("0.025", "-1", "0.25"))
    }
    done = _python(f"""\
        import importlib.util, sys
        import cdpr_jax
        spec = importlib.util.spec_from_file_location("cdpr_jax.settings", {str(patched)!r})
        settings = importlib.util.module_from_spec(spec)
        sys.modules["cdpr_jax.settings"] = settings
        spec.loader.exec_module(settings)

        from experiments import ConfigError, load_config

        assert load_config({str(plain)!r}, workspace=False).controller.line_search == 0.01
        c = load_config({str(studies["0.025"])!r}, workspace=False)
        options = {{**c.controller.options(), "duration": c.duration}}
        assert settings.ControllerSettings.build(**options).solver.line_search == 0.025
        for path in ({str(studies["-1"])!r}, {str(studies["0.25"])!r}):
            try:
                load_config(path, workspace=False)
            except ConfigError as exc:
                print(*exc.issues, sep="\\n")
        """)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == [
        f"{studies['-1']}:12: controller.line_search: Input should be greater than 0 (got -1)",
        f"{studies['0.25']}:12: controller.line_search: must not exceed branch_radius = 0.05",
    ]


ROBOTS = Path(__file__).resolve().parents[2] / "configs" / "robots"


def test_a_file_that_is_not_utf8_is_an_error_at_its_line(tmp_path):
    from typer.testing import CliRunner

    from experiments.cli import app

    path = tmp_path / "latin.yaml"
    path.write_bytes(GOOD.encode() + b'name: "caf\xe9"\n')  # Latin-1, not UTF-8
    (issue,) = errors(path).issues
    assert (issue.file, issue.line, issue.path) == (str(path), 14, "")
    assert issue.message.startswith("not UTF-8 text (byte 0xe9 at line 14, column 11")
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["run", str(path), "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert f"{path}:14: (document): not UTF-8 text" in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    assert not out.exists()
    # a robot file the study names: at the robot file's own line
    robot = tmp_path / "robot.yaml"
    robot.write_bytes((ROBOTS / "cogiro_paper.yaml").read_bytes() + b'notes: "\xff"\n')
    lines = robot.read_bytes().count(b"\n")
    study = write(tmp_path, GOOD.replace("robot: cogiro_paper", "robot: robot.yaml"))
    (issue,) = errors(study).issues
    assert (issue.file, issue.line) == (str(robot.resolve()), lines)
    assert "not UTF-8 text (byte 0xff at line" in issue.message


def test_an_invalid_required_block_does_not_hide_the_other_blocks_errors(tmp_path):
    # an invalid trajectory (a required block) and a dt2 that does not divide dt1
    text = GOOD.replace("radius: 1.0", "radius: -1.0").replace("dt2: 0.001", "dt2: 0.003")
    e = errors(write(tmp_path, text))
    assert {(i.path, i.line) for i in e.issues} == {
        ("trajectory.radius", 5),
        ("controller.dt2", 10),
    }
    # a robot that does not exist, and an invalid trajectory
    text = GOOD.replace("robot: cogiro_paper", "robot: nope").replace("radius: 1.0", "radius: -1")
    e = errors(write(tmp_path, text, "nope.yaml"))
    assert {i.path for i in e.issues} == {"robot", "trajectory.radius"}
    assert "'nope' not found" in str(e)
    # the controller's three timing checks, each on its own
    text = GOOD.replace("dt2: 0.001", "dt2: 0.003").replace("duration: 0.05", "duration: 0.052")
    text = text.replace(
        "  duration: 0.052\n", "  duration: 0.052\n  tau_min: 5.0\n  tau_max: 1.0\n"
    )
    e = errors(write(tmp_path, text, "timing.yaml"))
    assert [i.path for i in e.issues] == [
        "controller.dt2",
        "controller.duration",
        "controller.tau_max",
    ]


@pytest.mark.parametrize(
    ("old", "new", "path", "message"),
    [
        ("", "montecarlo: {samples: true}\n", "montecarlo.samples", "valid integer (got True)"),
        ("", "montecarlo: {samples: '4'}\n", "montecarlo.samples", "write it without quotes"),
        ("", "montecarlo: {samples: 4.0}\n", "montecarlo.samples", "valid integer (got 4.0)"),
        ("", "montecarlo: {samples: 4, seed: true}\n", "montecarlo.seed", "valid integer"),
        ("radius: 1.0", "radius: true", "trajectory.radius", "valid number (got True)"),
        ("radius: 1.0", "radius: '1.0'", "trajectory.radius", "valid number (got '1.0')"),
        ("dt2: 0.001", "dt2: 0.001\n  locate_events: 'yes'", "controller.locate_events", "true"),
        ("dt2: 0.001", "dt2: 0.001\n  locate_events: 1", "controller.locate_events", "(got 1)"),
        # YAML 1.1's booleans are text (YAML 1.2's booleans): refused, not read as true
        ("dt2: 0.001", "dt2: 0.001\n  locate_events: yes", "controller.locate_events", "true"),
        ("", "certification: {enabled: on}\n", "certification.enabled", "got 'on'"),
        ("dt2: 0.001", "dt2: 0.001\n  look_ahead: 2.0", "controller.look_ahead", "integer"),
        ("", "certification: {enabled: 'true'}\n", "certification.enabled", "valid boolean"),
        ("{kind: nominal}", "{kind: nominal}\n  stiffness_assumed: true",
         "uncertainty.stiffness_assumed", "valid number (got True)"),
        ("robot: cogiro_paper", "robot: {file: cogiro_paper, stiffness: '1000'}",
         "robot.stiffness", "valid number (got '1000')"),
    ],
)  # fmt: skip
def test_numbers_and_booleans_have_strict_types(tmp_path, old, new, path, message):
    text = GOOD.replace(old, new) if old else GOOD + new
    (issue,) = errors(write(tmp_path, text)).issues
    assert issue.path == path and message in issue.message
    key = f"{path.split('.')[-1]}:"
    assert issue.line == next(i for i, line in enumerate(text.splitlines(), 1) if key in line)


def test_yaml_1_1_booleans_are_text(tmp_path):
    """`name: no` is the name "no" (YAML 1.1 read it as false: "must be a string")."""
    text = "name: no\n" + GOOD
    assert load_config(write(tmp_path, text), workspace=False).name == "no"


def test_an_int_is_a_float_and_exponent_text_is_a_number(tmp_path):
    # YAML 1.1 reads 1e-9 and 1.0e8 (no dot, or no sign in the exponent) as text
    text = GOOD.replace("radius: 1.0", "radius: 1").replace(
        "  duration: 0.05\n", "  duration: 0.05\n  newton_tol: 1e-9\n"
    )
    c = load_config(write(tmp_path, text + "flags: {condition: 1.0e8}\n"), workspace=False)
    assert c.trajectory.radius == 1.0 and isinstance(c.trajectory.radius, float)
    assert (c.controller.newton_tol, c.flags.condition) == (1e-9, 1e8)
    # a robot file: the same types (its stiffness written as 5.0e4 reads as the number)
    robot = (
        (ROBOTS / "cogiro_paper.yaml").read_text().replace("stiffness: 1000.0", "stiffness: 5.0e4")
    )
    (tmp_path / "robot.yaml").write_text(robot)
    study = write(tmp_path, GOOD.replace("robot: cogiro_paper", "robot: robot.yaml"), "r.yaml")
    load_config(study, workspace=False)
    (tmp_path / "robot.yaml").write_text(robot.replace("mass: 0.10193679918450561", "mass: true"))
    (issue,) = errors(study).issues
    mass = next(i for i, line in enumerate(robot.splitlines(), 1) if line.startswith("mass:"))
    assert (issue.path, issue.line) == ("mass", mass) and "valid number (got True)" in issue.message


def test_non_positive_commanded_rest_lengths_are_refused(tmp_path):
    import re

    import numpy as np

    import cdpr_jax
    from experiments._config import robot_of

    # K_assumed = 0.01 N/m: tau / K_assumed is tens of metres, longer than any cable
    soft = GOOD.replace("robot: cogiro_paper", "robot: {file: cogiro_paper, stiffness: 0.01}")
    path = write(tmp_path, soft + "  stiffness_assumed: 0.01\n")
    (issue,) = errors(path, workspace=True).issues
    assert (issue.path, issue.line) == ("uncertainty.stiffness_assumed", 14)
    assert "cable 1 at t = 0 s (position [1.0, 0.0, 2.0] m)" in issue.message
    found = re.search(r"= (\S+) m - (\S+) N / (\S+) N/m = (\S+) m", issue.message)
    rho, tau, k, l0 = map(float, found.groups())
    start = cdpr_jax.Pose(np.array([1.0, 0.0, 2.0]), np.eye(3))
    config = load_config(write(tmp_path, GOOD, "good.yaml"), workspace=True)
    cable_1 = float(cdpr_jax.inverse_kinematics(robot_of(config), start)[0])
    assert rho == pytest.approx(cable_1, rel=1e-5)  # the message's 6 digits
    assert k == 0.01 and l0 < 0 and l0 == pytest.approx(rho - tau / k, abs=1e-3)
    assert f"K_assumed must exceed tau / rho = {tau / rho:.4g}" in issue.message
    # the robot's own stiffness as the controller's K: reported at the robot's field
    (issue,) = errors(write(tmp_path, soft, "soft.yaml"), workspace=True).issues
    assert (issue.path, issue.line) == ("robot.stiffness", 1)
    assert "non-positive commanded rest length" in issue.message


def test_a_sweep_point_outside_the_workspace_is_reported_at_its_sweep_entry(tmp_path):
    text = GOOD + "sweep:\n  grid:\n    trajectory.radius: [1.0, 30.0]\n"
    (issue,) = errors(write(tmp_path, text), workspace=True).issues
    assert (issue.path, issue.line) == ("sweep.grid.trajectory.radius", 16)
    assert issue.message.startswith("sweep point p001_radius=30: trajectory: leaves the static")


def test_a_tuned_stiffness_assumed_must_command_positive_rest_lengths(tmp_path):
    tune = (
        "tune:\n"
        "  variables:\n"
        "    stiffness_assumed: {lower: LOWER, upper: 1500.0}\n"
        "  objective: {figure: max_position_error_m}\n"
    )
    load_config(write(tmp_path, GOOD + tune.replace("LOWER", "300.0")), workspace=True)
    path = write(tmp_path, GOOD + tune.replace("LOWER", "0.01"), "soft.yaml")
    (issue,) = errors(path, workspace=True).issues
    assert (issue.path, issue.line) == ("tune.variables.stiffness_assumed.lower", 16)
    assert issue.message.startswith(
        "stiffness_assumed = 0.01 N/m: non-positive commanded rest length: cable 1 at t = 0 s"
    )


def test_the_controllers_tension_range_must_lie_within_the_cables_rating(tmp_path):
    """A robot's tension_min / tension_max are what its cables are rated for; the tension
    distribution commands tensions in [tau_min, tau_max] only, so a range outside the
    rating is refused at the controller's field, naming the cable and the robot file's
    line; within it the study loads."""
    rated = GOOD.replace("robot: cogiro_paper", "robot: {file: cogiro, tension_min: 10.0}")
    by_path = {i.path: i for i in errors(write(tmp_path, rated)).issues}
    assert set(by_path) == {"controller.tau_max", "controller.tau_min"}
    high = by_path["controller.tau_max"].message
    assert high.startswith("tau_max = inf N is above cable 1's rated tension_max = 5000 N (")
    assert "cogiro.yaml:35)" in high and high.endswith("set controller.tau_max to at most 5000 N")
    low = by_path["controller.tau_min"].message
    assert "below cable 1's rated tension_min = 10 N" in low and "at least 10 N" in low
    inside = rated.replace("  dt2: 0.001\n", "  dt2: 0.001\n  tau_min: 10.0\n  tau_max: 4000.0\n")
    assert (
        load_config(write(tmp_path, inside, "inside.yaml"), workspace=False).controller.tau_max
        == 4000
    )
