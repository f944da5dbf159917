"""End to end: the CLI on a tiny single run (duration 0.05 s), stored results, reports, and
the Monte-Carlo store / certification / report path (with a stand-in result, and with the
real `cdpr_jax.run_montecarlo` once it exists)."""

from __future__ import annotations

import json
import os
import platform
import textwrap

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import experiments
from experiments.cli import app

from .test_config import GOOD

runner = CliRunner()

TINY = GOOD.replace(
    "  stiffness: {kind: nominal}\n",
    "  stiffness: {kind: fixed, values: [1050, 900, 950, 1020, 1010, 1000, 1040, 980]}\n"
    "  measurement_error: {distribution: uniform, low: -0.01, high: 0.1, unit: mm}\n",
)


@pytest.fixture(scope="module")
def single_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("single")
    cfg = tmp / "tiny.yaml"
    cfg.write_text(TINY)
    out = tmp / "out"
    result = runner.invoke(app, ["run", str(cfg), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "compiling the step first" in result.output
    return cfg, out


def test_single_run_outputs(single_run):
    _, out = single_run
    for name in (
        "metrics.json",
        "timeseries.parquet",
        "events.parquet",
        "manifest.json",
        "fig1_position_error.png",
        "fig2_cable1_tension.png",
        "_COMPLETE",
    ):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    for k in (
        "max_position_error_m",
        "mean_position_error_m",
        "max_tension_deviation_N",
        "mean_tension_deviation_N",
        "max_tension_deviation_pct",
        "mean_tension_deviation_pct",
        "slack_fraction",
        "configuration_changes",
    ):
        assert k in metrics, k
    assert len(metrics["slack_fraction"]) == 8
    assert metrics["max_position_error_m"] >= metrics["mean_position_error_m"] > 0
    res = experiments.load(out)
    assert res.kind == "run"
    ts = res["timeseries"]
    assert len(ts) == 50 and np.isclose(ts["t_s"].iloc[-1], 0.05)
    assert (ts.filter(like="tension_").to_numpy() >= 0).all()
    m = res.manifest
    assert m["config"]["controller"]["duration"] == 0.05
    assert m["stiffness_N_per_m"][1] == 900.0 and "numpy" in m["versions"]
    # what XLA compiled for (the last bits of the results depend on the CPU's vector ISA)
    assert m["versions"]["xla_flags"] == os.environ.get("XLA_FLAGS", "")
    assert m["versions"]["cpu"].startswith(platform.machine())
    nominal = json.loads((out / "metrics_nominal.json").read_text())
    assert nominal["max_position_error_m"] < metrics["max_position_error_m"]


def test_single_run_report_and_refusal_to_overwrite(single_run):
    cfg, out = single_run
    result = runner.invoke(app, ["report", str(out)])
    assert result.exit_code == 0, result.output
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "Configuration" in html
    md = (out / "report.md").read_text()
    assert "figures/report_fig1_position_error.png" in md
    assert (out / "figures" / "report_fig1_position_error.png").is_file()
    again = runner.invoke(app, ["run", str(cfg), "--out", str(out)])
    assert again.exit_code == 2 and "--force" in again.output


def test_cli_help():
    for args in (
        [],
        ["--help"],
        *([c, "--help"] for c in ("run", "sweep", "certify", "report", "bench", "validate")),
    ):
        result = runner.invoke(app, list(args))
        assert result.exit_code in (0, 2), args
        assert "Usage" in result.output


def _unset_jax_cache_variables(monkeypatch):
    """The variables `cli._compilation_cache` sets, unset now and restored after the test."""
    for name in ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"):
        monkeypatch.setenv(name, "placeholder")  # recorded, so that teardown restores it
        monkeypatch.delenv(name)


@pytest.mark.parametrize("value", ["off", "OFF", " none ", "0", "false", ""])
def test_cli_compilation_cache_turned_off(monkeypatch, value):
    from experiments import cli

    _unset_jax_cache_variables(monkeypatch)
    monkeypatch.setenv("CDPR_JAX_CACHE_DIR", value)
    cli._compilation_cache()
    assert "JAX_COMPILATION_CACHE_DIR" not in os.environ


def test_cli_compilation_cache_folder(monkeypatch, tmp_path):
    """The folder is CDPR_JAX_CACHE_DIR, else $XDG_CACHE_HOME/cdpr-jax/jax; a
    JAX_COMPILATION_CACHE_DIR already set is left alone."""
    from experiments import cli

    _unset_jax_cache_variables(monkeypatch)
    monkeypatch.setenv("CDPR_JAX_CACHE_DIR", str(tmp_path / "mine"))
    cli._compilation_cache()
    assert os.environ["JAX_COMPILATION_CACHE_DIR"] == str(tmp_path / "mine")
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    monkeypatch.delenv("CDPR_JAX_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    cli._compilation_cache()
    assert os.environ["JAX_COMPILATION_CACHE_DIR"] == str(tmp_path / "xdg" / "cdpr-jax" / "jax")
    monkeypatch.setenv("CDPR_JAX_CACHE_DIR", str(tmp_path / "other"))
    cli._compilation_cache()  # already set: left alone
    assert os.environ["JAX_COMPILATION_CACHE_DIR"] == str(tmp_path / "xdg" / "cdpr-jax" / "jax")


def test_cli_validate_exit_codes(tmp_path):
    good = tmp_path / "good.yaml"
    good.write_text(GOOD)
    bad = tmp_path / "bad.yaml"
    bad.write_text(GOOD.replace("dt2: 0.001", "dt2: 0.003"))
    ok = runner.invoke(app, ["validate", str(good), "--no-workspace"])
    assert ok.exit_code == 0 and "ok" in ok.output
    ko = runner.invoke(app, ["validate", str(good), str(bad)])
    assert ko.exit_code == 2
    assert f"{bad}:10: controller.dt2" in ko.output
    assert not list(tmp_path.glob("*/"))  # nothing written
    missing = runner.invoke(app, ["run", str(bad), "--out", str(tmp_path / "o")])
    assert missing.exit_code == 2 and not (tmp_path / "o").exists()


# ------------------------------------------------------------------ Monte-Carlo path

MC = TINY + textwrap.dedent("""\
    montecarlo: {samples: 6, seed: 3, chunk_steps: 20, trace_samples: [0], record_capacity: 50}
    certification: {enabled: true, stream: false, max_steps: 2}
    """)


class _StandIn:
    """A Monte-Carlo result with the documented attributes, and real flagged records."""

    def __init__(self, n=6, m=8):
        from certify._float_fk import cogiro_record

        rng = np.random.default_rng(0)
        cols = {"sample_id": np.arange(n)}
        for k in experiments._run.SCALAR_METRICS:
            cols[k] = rng.random(n)
        for i in range(1, m + 1):
            cols[f"slack_fraction_{i}"] = np.where(rng.random(n) < 0.3, 0.1, 0.0)
        self.per_sample = pd.DataFrame(cols)
        t = np.arange(1, 11) * 0.005

        def band(s):
            cols = {"mean": t, "q05": t / 2, "q50": t, "q95": 2 * t, "q99": 3 * t}
            return pd.DataFrame({"t_s": t, "signal": s, **cols})

        self.bands = pd.concat([band("position_error_m"), band("tension_1_N")])
        self.optimal = pd.DataFrame({"t_s": t, "optimal_tension_1_N": t})
        self.traces = pd.DataFrame({"sample_id": 0, "t_s": t, "position_error_m": t})
        self.records = [
            cogiro_record(rng)[0].__class__.from_dict(
                {**cogiro_record(rng)[0].to_dict(), "sample_id": j, "step_index": 5}
            )
            for j in range(3)
        ]
        self.flag_counts = {"flagged_steps": 7, "records_kept": 3, "records_dropped": 0}
        self.timings = {"compile_s": 0.0, "run_s": 0.0, "sample_steps_per_s": 1.0}

    def summary(self):
        return experiments._stats.describe(self.per_sample, ["max_position_error_m"])


def _store_and_certify(tmp_path, stand_in):
    """Write `stand_in` as the result folder of the MC config, run `cdpr-mc certify` on it;
    returns the folder and the command's output."""
    cfg_path = tmp_path / "mc.yaml"
    cfg_path.write_text(MC)
    config = experiments.load_config(cfg_path, workspace=False)
    out = tmp_path / "mc"
    experiments._store.publish_folder(
        out, lambda folder: experiments._run.write_mc_result(config, folder, stand_in, 0.1)
    )
    result = runner.invoke(app, ["certify", str(out)])
    assert result.exit_code == 0, result.output
    return out, result.output


def test_mc_store_certify_report_with_stand_in(tmp_path):
    out, _ = _store_and_certify(tmp_path, _StandIn())
    cert = json.loads((out / "certification.json").read_text())
    assert cert["verified"] == 2 and cert["subset"] and cert["records_kept"] == 3
    assert cert["certified"] + cert["refuted"] + cert["undecided"] == 2
    lo, hi = cert["refuted_fraction_ci95"]
    assert 0 <= lo <= cert["refuted_fraction"] <= hi <= 1
    res = experiments.load(out)
    assert len(res["certificates"]) == 2 and "unreliable" in res["per_sample"]
    assert len(res.records) == 3
    assert runner.invoke(app, ["report", str(out)]).exit_code == 0
    md = (out / "report.md").read_text()
    assert "## Certification" in md and "2 verified" in md and "Slack probability" in md


def test_records_of_lost_samples_are_counted_not_verified(tmp_path):
    # a sample lost before the step (no equilibrium: NaN start pose) holds nothing to verify
    stand_in = _StandIn()
    lost = stand_in.records[1].to_dict()
    lost["position_start"] = [float("nan")] * 3
    lost["position_end"] = [float("nan")] * 3
    stand_in.records[1] = stand_in.records[1].__class__.from_dict(lost)
    out, output = _store_and_certify(tmp_path, stand_in)
    assert "1 records of lost samples not verified" in output
    cert = json.loads((out / "certification.json").read_text())
    # max_steps 2 of the 2 records left: all of them, no subset
    assert cert["records_kept"] == 3 and cert["records_lost"] == 1
    assert cert["verified"] == 2 and not cert["subset"]
    certs = experiments.load(out)["certificates"]
    assert sorted(certs["sample_id"]) == [0, 2]
    assert runner.invoke(app, ["report", str(out)]).exit_code == 0
    text = (out / "report.md").read_text()
    assert "3 records kept (0 dropped), 1 flagged steps of samples already lost before them" in text


@pytest.mark.skipif(
    not hasattr(__import__("cdpr_jax"), "run_montecarlo"),
    reason="cdpr_jax.run_montecarlo is not written yet (the lead's cdpr_jax/engine/montecarlo.py)",
)
@pytest.mark.heavy
def test_mc_study_with_events_end_to_end(tmp_path):
    # 10 cm of fresh measurement error: cables go slack and taut again, so steps are flagged.
    cfg = tmp_path / "mc.yaml"
    # streamed: every flagged step certified beside the simulation (one worker process)
    stream = "certification: {enabled: true, n_jobs: 1, keep_certified: 2}"
    cfg.write_text(
        MC.replace("unit: mm", "unit: m").replace(
            "certification: {enabled: true, stream: false, max_steps: 2}", stream
        )
    )
    out = tmp_path / "mc"
    result = runner.invoke(app, ["run", str(cfg), "--out", str(out), "--no-progress"])
    assert result.exit_code == 0, result.output
    # a status line before the (silent) setup and compilation
    assert "compiling the chunk program" in result.output
    res = experiments.load(out)
    for name in ("per_sample", "bands", "optimal", "traces", "summary", "certificates"):
        assert name in res, name
    assert len(res["per_sample"]) == 6
    assert res.manifest["flag_counts"]["flagged_steps"] > 0
    cert = res.certification
    fc = res.manifest["flag_counts"]
    assert cert["mode"] == "stream" and cert["all_verified"]
    assert cert["verified"] + cert["records_lost"] == fc["flagged_steps"] == cert["flagged_steps"]
    assert cert["certified"] + cert["refuted"] + cert["undecided"] == cert["verified"]
    assert len(res["certificates"]) == cert["verified"]
    # per flag kind: every step counts under each flag it carries
    certs = res["certificates"]
    for bit, kind in ((1, "cc_change"), (2, "near_slack")):
        of_kind = certs[(certs["flags"] & bit) != 0]
        assert cert["by_flag"][kind] == {
            s: int((of_kind["status"] == s).sum()) for s in ("certified", "refuted", "undecided")
        }
        assert len(of_kind) <= fc[kind]
    # which pass decided each step, and how each jump before a period was followed
    assert cert["by_method"] == certs["method"].value_counts().to_dict()
    assert sum(cert["by_method"].values()) == cert["verified"]
    proofs = certs["jump_proof"][certs["jump_proof"] != ""].value_counts().to_dict()
    assert cert["jump_proofs"] == proofs and set(proofs) <= {"events", "monotonicity"}
    ps = res["per_sample"]
    steps = ps[["steps_certified", "steps_refuted", "steps_undecided"]].to_numpy().sum()
    assert steps == cert["verified"]
    assert list(ps["doubtful"]) == list((ps["steps_refuted"] + ps["steps_undecided"]) > 0)
    # records.jsonl: the refuted and undecided steps and at most 2 certified ones
    assert len(res.records) == cert["refuted"] + cert["undecided"] + min(2, cert["certified"])
    assert runner.invoke(app, ["report", str(out)]).exit_code == 0
    assert "## Certification" in (out / "report.md").read_text()
    text = (out / "report.md").read_text()
    assert "The final status (certified, refuted or undecided) came from the fast interval" in text
    # the figures' captions say what they show of this short study (not "the first 3 s")
    assert "over the whole run (" in text and "first 3 s" not in text


def test_the_report_of_a_study_without_flagged_steps_says_so(tmp_path):
    """Nothing flagged: one sentence, not "of 0 flagged steps ... refuted fraction nan" and
    a table of the headline figures repeated 'without the doubtful samples'."""
    from types import SimpleNamespace

    from experiments._report import _certification, _certified_sentence, _Doc, _without_doubtful

    c = {"flagged_steps": 0, "verified": 0, "refuted_fraction_ci95": [np.nan, np.nan]}
    assert _certified_sentence(c, {}) == "No step was flagged, so there was nothing to certify."
    doc = _Doc(tmp_path)
    _certification(doc, SimpleNamespace(certification=c))
    ps = pd.DataFrame(
        {"max_position_error_m": [1e-3, 2e-3], "flagged_steps": [0, 0], "doubtful": False}
    )
    _without_doubtful(doc, ps, ["max_position_error_m"])
    text = doc.markdown()
    assert "nothing to certify" in text and "nan" not in text and "stand as they are" not in text
    _without_doubtful(doc, ps.assign(flagged_steps=[3, 0]), ["max_position_error_m"])
    assert "Every flagged step was certified" in doc.markdown()


def test_the_report_weighs_the_largest_tensions_against_the_cables_rating(tmp_path):
    """The manifest's cable rating (the robot's tension_max) against per_sample's
    max_tension_<i>_N: the samples over it counted per cable, or none said to be."""
    import cdpr_jax
    from experiments._report import _Doc, _rating
    from experiments._run import cable_rating
    from tests.helpers import ROBOTS

    # the manifest's record of a robot's rating (JSON has no infinity: an unbounded one None)
    paper = cable_rating(cdpr_jax.load_robot(ROBOTS / "cogiro_paper.yaml"))
    assert paper == {"tension_min_N": [0.0] * 8, "tension_max_N": [None] * 8}
    assert (
        cable_rating(cdpr_jax.load_robot(ROBOTS / "ipanema1.yaml"))["tension_max_N"] == [720.0] * 8
    )

    ps = pd.DataFrame({"max_tension_1_N": [500.0, 800.0, 700.0], "max_tension_2_N": 100.0})
    rating = {"tension_min_N": [0.0, 0.0], "tension_max_N": [720.0, None]}
    doc = _Doc(tmp_path)
    _rating(doc, ps, rating)
    text = doc.markdown()
    assert "**Cable rating exceeded** in 1 of 3 samples (cable 1: 1)" in text
    assert "800 N on cable 1, rated 720 N" in text
    doc = _Doc(tmp_path)
    _rating(doc, ps.assign(max_tension_1_N=[500.0, 600.0, 700.0]), rating)
    assert "No sample exceeds its cables' rating" in doc.markdown()
    doc = _Doc(tmp_path)
    _rating(doc, ps, {"tension_min_N": [0.0, 0.0], "tension_max_N": [None, None]})  # no rating
    _rating(doc, ps, None)  # an earlier folder
    assert doc.markdown().strip() == ""
