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
