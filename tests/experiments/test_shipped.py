"""The shipped robots and study configs: found by name (package data of an installed
distribution, the repository's configs/ folder in a checkout), by `robot: NAME` and by the
`cdpr-mc` commands."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from experiments import ConfigError, _shipped, load_config
from experiments._config import robot_file
from experiments.cli import app

from .test_config import GOOD, write

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
runner = CliRunner()


def test_every_shipped_file_resolves_by_name():
    assert _shipped.shipped_root() == CONFIGS  # a checkout: its own configs/ folder
    robots = sorted(p.stem for p in (CONFIGS / "robots").glob("*.yaml"))
    studies = sorted(p.stem for p in CONFIGS.glob("*.yaml"))
    assert _shipped.shipped_robots() == robots and "cogiro_paper" in robots
    assert _shipped.shipped_configs() == studies and "study_case2_quick" in studies
    for name in robots:
        path = CONFIGS / "robots" / f"{name}.yaml"
        assert _shipped.robot_path(name) == _shipped.robot_path(f"{name}.yaml") == path
    for name in studies:
        assert _shipped.config_path(name) == CONFIGS / f"{name}.yaml"


def test_the_package_data_of_an_installed_distribution_comes_first(tmp_path, monkeypatch):
    """An installed package carries experiments/configs/: `importlib.resources` finds it."""
    package = tmp_path / "experiments"
    (package / "configs" / "robots").mkdir(parents=True)
    (package / "configs" / "robots" / "only_here.yaml").write_text("name: x\n")
    (package / "configs" / "study_here.yaml").write_text("name: y\n")
    asked = []

    def files(name):
        asked.append(name)
        return package

    monkeypatch.setattr(_shipped.importlib.resources, "files", files)
    assert _shipped.shipped_root() == package / "configs"
    assert _shipped.shipped_robots() == ["only_here"]
    assert _shipped.config_path("study_here") == package / "configs" / "study_here.yaml"
    assert set(asked) == {"experiments"}


def test_the_distribution_maps_the_shipped_folder():
    """setup.py maps the package experiments.configs onto configs/; pyproject's package data
    takes every YAML file of it and of its robots/ folder."""
    setup = (ROOT / "setup.py").read_text()
    assert '"experiments.configs": "configs"' in setup
    assert '"experiments.configs.robots"' in setup
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert data["package-data"] == {
        "experiments.configs": ["*.yaml"],
        "experiments.configs.robots": ["*.yaml"],
    }
    assert not [p for p in CONFIGS.rglob("*") if p.is_file() and p.suffix != ".yaml"]
    assert {p.parent for p in CONFIGS.rglob("*.yaml")} == {CONFIGS, CONFIGS / "robots"}


def test_a_study_outside_the_repository_names_a_shipped_robot(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for robot in ("cogiro_paper", "cogiro_paper.yaml", "{file: cogiro_paper}"):
        config = load_config(write(tmp_path, GOOD.replace("cogiro_paper", robot)), workspace=False)
        assert robot_file(config) == CONFIGS / "robots" / "cogiro_paper.yaml"


def test_a_file_beside_the_study_comes_before_the_shipped_robot(tmp_path):
    own = tmp_path / "cogiro_paper.yaml"
    own.write_text((CONFIGS / "robots" / "cogiro_paper.yaml").read_text())
    config = load_config(
        write(tmp_path, GOOD.replace("cogiro_paper", "cogiro_paper.yaml")), workspace=False
    )
    assert robot_file(config) == own


def test_an_unknown_robot_name_lists_the_shipped_ones(tmp_path):
    path = write(tmp_path, GOOD.replace("cogiro_paper", "cogiro_papr"))
    with pytest.raises(ConfigError) as info:
        load_config(path, workspace=False)
    (issue,) = info.value.issues
    assert issue.path == "robot" and issue.line == 1
    assert "'cogiro_papr' not found" in issue.message
    assert str(tmp_path / "cogiro_papr") in issue.message
    assert "shipped: " + ", ".join(_shipped.shipped_robots()) in issue.message
    with pytest.raises(FileNotFoundError, match="no shipped robot 'robots/cogiro_paper'"):
        _shipped.robot_path("robots/cogiro_paper")  # a shipped name has no folder part


def test_the_commands_take_a_shipped_config_by_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ok = runner.invoke(app, ["validate", "study_case2_quick", "--no-workspace"])
    used = CONFIGS / "study_case2_quick.yaml"
    assert ok.exit_code == 0, ok.output
    assert f"study_case2_quick: the shipped config {used}" in ok.output
    assert f"{used}: ok" in ok.output
    ko = runner.invoke(app, ["validate", "study_case2_quik", "--no-workspace"])
    assert ko.exit_code == 2
    assert "study_case2_quik: no such file, and no shipped config" in ko.output
    assert ", ".join(_shipped.shipped_configs()) in ko.output
    for command in ("run", "sweep", "tune"):
        result = runner.invoke(app, [command, "nope", "--out", "o"])
        assert result.exit_code == 2 and "no shipped config 'nope'" in result.output, command
    assert not list(tmp_path.iterdir())  # nothing written


def test_the_configs_command_lists_every_shipped_file():
    result = runner.invoke(app, ["configs"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0] == f"shipped study configs ({CONFIGS}):"
    rows = {line.split()[0]: line.split()[1:3] for line in lines if line.startswith("  ")}
    assert set(rows) == {*_shipped.shipped_configs(), *_shipped.shipped_robots()}
    assert rows["study_case2_quick"] == ["cdpr-mc", "run"]
    assert rows["sweep_dt"] == ["cdpr-mc", "sweep"]
    assert rows["tune_case2"] == ["cdpr-mc", "tune"]
    assert f"shipped robots ({CONFIGS / 'robots'}):" in lines
