"""Sweep expansion (grid, zip, names) and resumable, atomic point folders."""

from __future__ import annotations

import json

import pytest
import yaml

from experiments import expand_sweep, load_config, run_sweep

from .test_config import GOOD


def test_grid_expansion_and_names():
    pts = expand_sweep(
        {"uncertainty.stiffness.fraction": [0.02, 0.05], "controller.dt2": [1e-3]}, {}
    )
    assert [p.name for p in pts] == ["p000_fraction=0.02_dt2=0.001", "p001_fraction=0.05_dt2=0.001"]
    assert pts[1].overrides == {"uncertainty.stiffness.fraction": 0.05, "controller.dt2": 0.001}


def test_grid_times_zip():
    pts = expand_sweep({"a.k": [1, 2]}, {"controller.dt1": [0.01, 0.02], "controller.dt2": [1, 2]})
    assert len(pts) == 4
    assert pts[1].name == "p001_k=1_dt1=0.02_dt2=2"
    assert [p.overrides["controller.dt2"] for p in pts] == [1, 2, 1, 2]


def test_clashing_labels_use_full_paths():
    pts = expand_sweep({"robot.mass": [1.0], "uncertainty.measurement_error.high": [0.1]}, {})
    assert pts[0].name == "p000_mass=1_high=0.1"
    pts = expand_sweep({"flags.condition": [1.0], "controller.condition": [2]}, {})
    assert pts[0].name == "p000_flags.condition=1_controller.condition=2"


def test_zip_lengths_must_match(tmp_path):
    from experiments import ConfigError

    path = tmp_path / "s.yaml"
    path.write_text(
        GOOD + "sweep:\n  zip:\n    controller.dt1: [0.005, 0.01]\n    controller.dt2: [0.001]\n"
    )
    with pytest.raises(ConfigError, match="same length"):
        load_config(path, workspace=False)


def fake_run(cfg, folder):
    """A point's run without JAX: the manifest and metrics a single run writes."""
    (folder / "manifest.json").write_text(json.dumps({"kind": "run"}))
    (folder / "metrics.json").write_text("{}")
    return {"ok": 1}


def test_resume_after_interruption(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(
        GOOD + "sweep:\n  grid:\n    uncertainty.stiffness.fraction: [0.0, 0.01, 0.02]\n"
    )
    config = load_config(path, workspace=False)
    raw = yaml.safe_load(path.read_text())
    root = tmp_path / "out"
    calls = []

    def runner(cfg, folder):
        calls.append(cfg.uncertainty.stiffness.fraction)
        fake_run(cfg, folder)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return {"fraction": cfg.uncertainty.stiffness.fraction}

    with pytest.raises(KeyboardInterrupt):
        run_sweep(config, raw, root, runner, echo=lambda s: None)
    names = sorted(p.name for p in root.iterdir() if not p.name.startswith("."))
    assert names == ["manifest.json", "p000_fraction=0"], names  # nothing half-written
    assert (root / "p000_fraction=0" / "_COMPLETE").is_file()

    calls.clear()
    manifest = run_sweep(config, raw, root, fake_run, echo=lambda s: None)
    assert [e["status"] for e in manifest["points"]] == ["complete"] * 3
    assert manifest["points"][0]["summary"] == {"fraction": 0.0}  # kept from the first run
    on_disk = json.loads((root / "manifest.json").read_text())
    assert on_disk["kind"] == "sweep" and len(on_disk["points"]) == 3
    point = json.loads((root / "p001_fraction=0.01" / "point.json").read_text())
    assert point["config"]["uncertainty"]["stiffness"]["fraction"] == 0.01
    assert not list(root.glob(".tmp-*"))
