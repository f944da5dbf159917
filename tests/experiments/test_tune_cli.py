"""`cdpr-mc tune`: the `tune` block's checks (file, line, field), the ready-to-run best
config, the held-out statistics, and (slow) the whole command and its report."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest
import yaml

from experiments import ConfigError, load_config
from experiments._config import build, validate_data
from experiments._tune import best_config, risk_ci
from tests.helpers import ROOT

STUDY = """\
name: tiny_tune
robot: cogiro_paper
trajectory:
  kind: line
  start: [0.0, 0.0, 2.0]
  end: [0.05, 0.02, 2.01]
  duration: 0.2
  time_law: constant
controller:
  law: velocity
  measure_every: inner
  velocity_gain: 2.0
  duration: 0.05
  locate_events: false
uncertainty:
  stiffness: {kind: uniform_pct, fraction: 0.05}
  stiffness_assumed: 1000.0
  measurement_error:
    {distribution: uniform, low: -0.01, high: 0.1, unit: cm, mode: fresh, location: encoder}
tune:
  samples: 4
  variables:
    velocity_gain: {lower: 0.5, upper: 8.0, scale: log}
    tau_min: {lower: 0.0, upper: 0.38}
  objective: {figure: max_tension_deviation_pct, risk: mean, temperature: 1.0}
  constraints:
    - {figure: max_position_error_m, risk: quantile, level: 0.9, limit: 1.0e-3}
  optimiser: {name: adam, learning_rate: 0.1, steps: 2, patience: 2}
  heldout: {samples: 8, seed: 5}
  sensitivity: {samples: 4, sobol_base: 4}
"""


def write(tmp_path, text, name="study.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def line_of(text, fragment):
    """1-based line of the first line of `text` that contains `fragment`."""
    return next(i + 1 for i, line in enumerate(text.splitlines()) if fragment in line)


def issues(path, workspace=False):
    with pytest.raises(ConfigError) as info:
        load_config(path, workspace=workspace)
    return {(i.path, i.line): i.message for i in info.value.issues}


def test_tune_block_is_valid(tmp_path):
    c = load_config(write(tmp_path, STUDY), workspace=False)
    assert set(c.tune.variables) == {"velocity_gain", "tau_min"}
    assert c.tune.optimiser.name == "adam" and c.tune.constraints[0].weight == 100.0


def test_tune_errors_name_field_and_line(tmp_path):
    text = (
        STUDY.replace("  law: velocity\n", "  law: proportional\n")
        .replace("velocity_gain: 2.0", "proportional_gain: 100.0")
        .replace("tau_min: {lower: 0.0, upper: 0.38}", "tau_min: {lower: 0.2, upper: 0.1}")
        .replace("sobol_base: 4", "sobol_base: 6")
        .replace("name: adam", "name: newton")
        .replace(
            "    velocity_gain: {lower: 0.5",
            "    stiffness_assumed: {lower: 900.0, upper: 1100.0}\n    velocity_gain: {lower: 0.5",
        )
    )
    found = issues(write(tmp_path, text))
    paths = {p for p, _ in found}
    assert {
        "tune.variables.tau_min",
        "tune.sensitivity.sobol_base",
        "tune.optimiser.name",
    } <= paths, found
    lines = {p: line for p, line in found}
    assert lines["tune.sensitivity.sobol_base"] == line_of(text, "sobol_base: 6")
    tau = ("tune.variables.tau_min", line_of(text, "tau_min: {lower: 0.2"))
    assert "must exceed lower" in found[tau]


def test_tune_cross_field_errors(tmp_path):
    per_cable = "[" + ", ".join(["1000.0"] * 7 + ["1100.0"]) + "]"
    text = (
        STUDY.replace("  law: velocity\n", "  law: proportional\n")
        .replace(
            "    velocity_gain: {lower: 0.5",
            "    stiffness_assumed: {lower: 900.0, upper: 1100.0}\n    velocity_gain: {lower: 0.5",
        )
        .replace("stiffness_assumed: 1000.0", f"stiffness_assumed: {per_cable}")
    )
    found = issues(write(tmp_path, text))
    gain = ("tune.variables.velocity_gain", line_of(text, "velocity_gain: {lower"))
    assert "velocity_gain needs 'velocity'" in found[gain]
    stiff = ("tune.variables.stiffness_assumed", line_of(text, "stiffness_assumed: {lower"))
    assert "differs per cable" in found[stiff]
    text = STUDY.replace(
        "  measurement_error:\n",
        "  initial_pose_error: {distribution: uniform, position: 1.0e-3}\n  measurement_error:\n",
    )
    found = issues(write(tmp_path, text))
    tau = ("tune.variables.tau_min", line_of(text, "tau_min: {lower"))
    assert "start's tensions" in found[tau]


def test_assumed_stiffness_is_a_variable_of_a_random_real_stiffness(tmp_path):
    """The assumed stiffness is tuned apart from the real cables' nominal (any stiffness
    model): the best config sets both, and builds a study whose real draws are the same."""
    text = STUDY.replace(
        "    velocity_gain: {lower: 0.5",
        "    stiffness_assumed: {lower: 500.0, upper: 1500.0}\n    velocity_gain: {lower: 0.5",
    )
    path = write(tmp_path, text)
    config = load_config(path, workspace=False)
    data = best_config(config, yaml.safe_load(text), {"stiffness_assumed": 640.0})
    assert data["uncertainty"]["stiffness_assumed"] == 640.0
    assert data["uncertainty"]["stiffness_nominal"] == 1000.0
    best = validate_data(data, str(tmp_path / "best_config.yaml"), workspace=False)
    built = build(best)
    np.testing.assert_array_equal(built.stiffness_assumed, np.full(8, 640.0))
    np.testing.assert_array_equal(built.real_nominal, np.full(8, 1000.0))


def test_tau_min_upper_bound_leaves_the_workspace(tmp_path):
    text = STUDY.replace("tau_min: {lower: 0.0, upper: 0.38}", "tau_min: {lower: 0.0, upper: 0.6}")
    found = issues(write(tmp_path, text), workspace=True)
    ((path, line), message) = next(iter(found.items()))
    assert (path, line) == ("tune.variables.tau_min.upper", line_of(text, "upper: 0.6"))
    assert "tau_min = 0.6 N" in message and "leaves the static workspace" in message


def test_best_config_is_a_ready_to_run_study(tmp_path):
    path = write(tmp_path, STUDY)
    config = load_config(path, workspace=False)
    raw = yaml.safe_load(path.read_text())
    data = best_config(config, raw, {"velocity_gain": 3.25, "tau_min": 0.37})
    assert "tune" not in data
    assert data["controller"]["velocity_gain"] == 3.25 and data["controller"]["tau_min"] == 0.37
    assert data["montecarlo"] == {"samples": 8, "seed": 5}
    assert data["robot"].endswith("cogiro_paper.yaml")
    # the text written to best_config.yaml, read back from another folder
    other = tmp_path / "elsewhere"
    other.mkdir()
    text = yaml.safe_dump(data, sort_keys=False)
    again = validate_data(yaml.safe_load(text), str(other / "best_config.yaml"), workspace=False)
    assert again.controller.velocity_gain == 3.25 and again.montecarlo.samples == 8
    # a study with its own montecarlo block (the tuning's samples may be its first ones):
    # the best config runs the held-out samples, the block's other fields kept
    own = STUDY + "montecarlo: {samples: 512, seed: 0, chunk_steps: 100}\n"
    config = load_config(write(tmp_path, own, "own.yaml"), workspace=False)
    data = best_config(config, yaml.safe_load(own), {"velocity_gain": 3.25})
    assert data["montecarlo"] == {"samples": 8, "seed": 5, "chunk_steps": 100}


def test_heldout_intervals(rng):
    x = rng.exponential(size=400)
    m, lo, hi = risk_ci(x, "mean", 0.5)
    assert lo < m < hi and m == pytest.approx(x.mean())
    # bootstrap interval of the 0.9 quantile: around it, and about as wide as the exact
    # order-statistic interval (ranks 360 +- 1.96 sqrt(400 0.9 0.1) = 360 +- 12)
    q, qlo, qhi = risk_ci(x, "quantile", 0.9)
    order = np.sort(x)
    assert qlo < q < qhi
    assert order[340] < qlo and qhi < order[380]
    assert all(np.isnan(risk_ci(np.array([1.0, np.nan]), "cvar", 0.5)))


@pytest.mark.slow
def test_tune_command_and_report(tmp_path):
    import subprocess
    import sys

    from experiments import load

    config = write(tmp_path, STUDY)
    out = tmp_path / "tuned"
    run = [sys.executable, "-c", "from experiments.cli import main; main()"]
    done = subprocess.run(
        [*run, "tune", str(config), "--out", str(out), "--no-progress"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    # a line as each stage starts (their compilations take minutes)
    for stage in ("cdpr-mc: tuning velocity_gain", "the held-out comparison", "the sensitivity"):
        assert stage in done.stderr, done.stderr
    res = load(out)
    assert res.kind == "tune"
    h = res["history"]
    assert len(h) >= 2 and h["velocity_gain"].between(0.5, 8.0).all()
    s = res["heldout_summary"]
    obj = s[s.role == "objective"].iloc[0]
    assert obj.before_ci_low <= obj.before <= obj.before_ci_high
    held = res["heldout"]
    assert set(held.setting) == {"before", "after"} and len(held) == 16
    assert set(res["sobol"].input) >= {"stiffness_1", "measurement_error"}
    assert {"stiffness_1", "error_low", "error_high"} <= set(res["sensitivity_gradients"].input)
    # the best config runs as it is
    best = load_config(out / "best_config.yaml", workspace=False)
    assert best.controller.velocity_gain == pytest.approx(res.manifest["best"]["velocity_gain"])
    done = subprocess.run([*run, "report", str(out)], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    text = (out / "report.md").read_text()
    for heading in ("Tuning", "Held-out comparison", "gradients of the mean", "Sobol indices"):
        assert heading in text


def test_report_section_of_the_sensitivity(tmp_path):
    """The tune report's sensitivity part: the Sobol table (one row per input and figure,
    with the bootstrap half-widths) and its bar chart, the gradient table and its chart."""
    from types import SimpleNamespace

    import pandas as pd

    from experiments._report import _Doc
    from experiments._tune import report_tune

    inputs = ["stiffness_1", "stiffness_2", "measurement_error"]
    sobol = pd.DataFrame(
        {
            "input": inputs,
            "figure": "max_tension_deviation_pct",
            "S1": [0.0125, 0.0311, 0.8125],
            "S1_conf": [0.01, 0.02, 0.05],
            "ST": [0.0250, 0.0420, 0.9375],
            "ST_conf": [0.01, 0.02, 0.06],
            "variance": 4.0,
            "dropped_base_rows": 0,
        }
    )
    grads = pd.DataFrame(
        {
            "input": ["stiffness_1", "error_high"],
            "figure": "max_tension_deviation_pct",
            "mean": 114.0,
            "derivative": [0.02, 360.0],
            "ci_low": [0.01, 270.0],
            "ci_high": [0.03, 450.0],
            "input_value": [1000.0, 0.1],
            "elasticity": [0.175, 0.316],
            "per_pct": [0.2, 0.36],
        }
    )
    manifest = {
        "objective": "mean of max_tension_deviation_pct",
        "temperature": 1.0,
        "training": {"samples": 8, "seed": 0},
        "steps": 3,
        "best_step": 2,
        "stop_reason": "step limit (2 steps)",
        "initial": {"velocity_gain": 2.0},
        "best": {"velocity_gain": 1.5},
        "config": {"tune": {"variables": {"velocity_gain": {"lower": 0.5, "upper": 8.0}}}},
    }
    res = SimpleNamespace(
        manifest=manifest, tables={"sobol": sobol, "sensitivity_gradients": grads}
    )
    doc = _Doc(tmp_path)
    fig_dir = tmp_path / "figures"
    fig_dir.mkdir()
    report_tune(doc, res, fig_dir)
    text = doc.markdown()
    assert "Sobol indices of the uncertain inputs" in text
    rows = [line for line in text.splitlines() if line.startswith("| measurement_error |")]
    assert rows == [
        "| measurement_error | max_tension_deviation_pct | 0.8125 | 0.05 | 0.9375 | 0.06 |"
    ]
    assert sum(line.startswith("| stiffness_") for line in text.splitlines()) == 3  # 2 + 1
    for name in ("report_tune_sobol.png", "report_tune_gradients.png"):
        assert (fig_dir / name).stat().st_size > 1000
        assert f"figures/{name}" in text


def test_stiffness_nominal_errors_name_the_field(tmp_path):
    for value, message in (("[1000.0, 1000.0]", "2 values for 8 cables"), ("-5.0", "> 0")):
        text = STUDY.replace(
            "  stiffness_assumed: 1000.0\n",
            f"  stiffness_assumed: 1000.0\n  stiffness_nominal: {value}\n",
        )
        found = issues(write(tmp_path, text))
        key = ("uncertainty.stiffness_nominal", line_of(text, "stiffness_nominal:"))
        assert key in found, found
        assert message in found[key]


def test_the_schema_names_the_optimisers_the_library_builds():
    """The config schema's optimiser names (no JAX import there) are the library's."""
    from typing import get_args

    from cdpr_jax.design.tune import OPTIMISERS
    from experiments._schema import OptimiserName

    assert get_args(OptimiserName) == OPTIMISERS


def test_tune_figures_name_their_units(tmp_path, monkeypatch):
    """The history's axes: the objective with its figure's unit, each variable with its own;
    the held-out distributions with the figure's. Every control variable has a unit."""
    import pandas as pd

    from cdpr_jax.design.objective import CONTROL_VARIABLES, VARIABLE_UNITS, unit_of
    from experiments import _figures
    from experiments._tune import figure_distributions, figure_history

    assert set(VARIABLE_UNITS) == set(CONTROL_VARIABLES)
    assert unit_of("stiffness_offset_2") == "N/m" and unit_of("error_high") is None
    figs = []
    real = _figures._save
    monkeypatch.setattr(_figures, "_save", lambda fig, path: figs.append(fig) or real(fig, path))
    history = pd.DataFrame(
        {
            "step": [0, 1],
            "objective": [120.0, 110.0],
            "objective_exact": [121.0, 111.0],
            "velocity_gain": [2.0, 1.8],
            "tau_min": [0.1, 0.2],
            "grad_velocity_gain": [1.0, 0.5],
            "grad_tau_min": [-3.0, -1.0],
        }
    )
    figure_history(history, tmp_path / "h.png", "CVaR 0.9 of max_tension_deviation_pct")
    labels = [ax.get_ylabel() for ax in figs[-1].axes]
    assert labels == ["objective (%)", "velocity_gain (1)", "tau_min (N)"]
    assert figs[-1].axes[0].get_title() == "CVaR 0.9 of max_tension_deviation_pct"
    table = pd.DataFrame(
        {"setting": ["before", "after"] * 3, "max_position_error_m": np.linspace(1, 2, 6)}
    )
    figure_distributions(table, ["max_position_error_m"], tmp_path / "d.png")
    assert figs[-1].axes[0].get_xlabel() == "max_position_error_m (m)"


def test_the_python_tune_has_the_config_defaults():
    """`cdpr_jax.tune` and a config's `tune.optimiser` / `tune.samples` default alike."""
    import inspect

    import cdpr_jax
    from experiments._schema import TuneConfig, TuneOptimiserConfig

    params = inspect.signature(cdpr_jax.tune).parameters
    opt = TuneOptimiserConfig()
    for name in ("learning_rate", "steps", "patience", "tolerance"):
        assert params[name].default == getattr(opt, name), name
    assert params["optimiser"].default == opt.name
    assert params["n_samples"].default == TuneConfig.model_fields["samples"].default
