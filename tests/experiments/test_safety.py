"""Users' data is never lost and results are never stale or empty: the tool replaces only
complete results it wrote, one writer per folder, sweep points keyed by their config, stale
temporaries of dead processes cleaned, resource guards, atomic certify and report."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

import certify
import experiments
from experiments import _safety, _store
from experiments._lock import LockedError, folder_lock, lock_path
from experiments._run import run_into
from experiments._sweep import StaleSweepError, run_sweep
from experiments.cli import app

from .test_config import GOOD
from .test_pipeline import MC, TINY, _StandIn
from .test_sweep import fake_run

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[2]


def fake_result(folder):
    """What a single run writes, without JAX."""
    _store.write_json(folder / "manifest.json", {"kind": "run"})
    _store.write_json(folder / "metrics.json", {"max_position_error_m": 1e-3})
    (folder / "figures").mkdir()
    _store.write_json(folder / "figures" / "a.json", {})
    return {"ok": 1}


def published(tmp_path, name="res"):
    out = tmp_path / name
    run_into(out, fake_result)
    return out


def snapshot(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "tiny.yaml"
    path.write_text(TINY)
    return path


# ------------------------------------------------------------------ --force, --out


def test_force_never_deletes_the_working_folder_or_its_parents(tmp_path, monkeypatch, tiny):
    work = tmp_path / "d"
    work.mkdir()
    (work / "keep").write_text("mine")
    monkeypatch.chdir(work)
    for out in (".", "..", str(work)):
        result = runner.invoke(app, ["run", str(tiny), "--out", out, "--force"])
        assert result.exit_code == 2, result.output
        assert "working folder or one of its parents" in result.output
    assert (work / "keep").read_text() == "mine"
    assert sorted(p.name for p in work.iterdir()) == ["keep"]


def test_force_refuses_a_folder_of_the_users(tmp_path, tiny):
    u = tmp_path / "u"
    (u / "data").mkdir(parents=True)
    (u / "notes.txt").write_text("notes")
    (u / "data" / "x.csv").write_text("1,2")
    before = snapshot(u)
    result = runner.invoke(app, ["run", str(tiny), "--out", str(u), "--force"])
    assert result.exit_code == 2
    assert "not a result folder of cdpr-mc" in result.output and "notes.txt" in result.output
    assert snapshot(u) == before
    assert not list(tmp_path.glob(".tmp-*"))


def test_force_replaces_a_complete_result_and_nothing_else(tmp_path):
    out = published(tmp_path)
    marker = _safety.read_complete(out)
    assert marker["kind"] == "run" and "figures/a.json" in marker["files"]
    with pytest.raises(FileExistsError, match="--force"):
        run_into(out, fake_result)
    run_into(out, fake_result, force=True)  # a clean result of the tool: replaced
    assert _safety.is_complete_result(out)
    (out / "figures" / "my_plot.png").write_text("mine")
    with pytest.raises(_safety.FolderError, match="figures/my_plot.png"):
        run_into(out, fake_result, force=True)
    assert (out / "figures" / "my_plot.png").read_text() == "mine"


def test_unfinished_or_foreign_tool_folders_are_not_replaced(tmp_path):
    out = published(tmp_path)
    (out / "_COMPLETE").unlink()
    with pytest.raises(_safety.FolderError, match="unfinished"):
        run_into(out, fake_result, force=True)
    fake = tmp_path / "fake"
    fake.mkdir()
    (fake / "manifest.json").write_text('{"kind": "run"}')
    (fake / "_COMPLETE").write_text("1700000000.0\n")  # not the tool's marker
    with pytest.raises(_safety.FolderError, match="not a result folder of cdpr-mc"):
        run_into(fake, fake_result, force=True)


def test_file_modes(tmp_path):
    old = os.umask(0o022)
    try:
        out = published(tmp_path)
    finally:
        os.umask(old)
    for p in [out, *out.rglob("*")]:
        mode = p.stat().st_mode & 0o777
        assert mode == (0o755 if p.is_dir() else 0o644), (p, oct(mode))


def test_ctrl_c_prints_a_message_and_leaves_nothing(tmp_path, monkeypatch, tiny):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(experiments._run, "run_study", interrupted)
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(tiny), "--out", str(out)])
    assert result.exit_code == 130
    assert "interrupted (Ctrl-C): nothing was written" in result.output
    assert not out.exists() and not list(tmp_path.glob(".tmp-*"))


def _swallowed_ctrl_c():
    """Ctrl-C whose KeyboardInterrupt is eaten where it lands (as in a callback the runtime
    calls on its own, JAX's gc hook, which prints "Exception ignored in ...")."""
    import signal

    try:
        signal.raise_signal(signal.SIGINT)
    except KeyboardInterrupt:
        pass


def test_a_swallowed_ctrl_c_still_stops_run_and_sweep(tmp_path, monkeypatch, tiny):
    """The command never exits 0 after Ctrl-C: nothing is put in place after it, a sweep
    starts no further point, exit 130 with the usual message."""

    def run_study(cfg, folder, **kw):
        _swallowed_ctrl_c()
        return fake_run(cfg, folder)

    monkeypatch.setattr(experiments._run, "run_study", run_study)
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(tiny), "--out", str(out)])
    assert result.exit_code == 130, result.output
    assert "interrupted (Ctrl-C): nothing was written" in result.output
    assert not out.exists() and not list(tmp_path.glob(".tmp-*"))
    (tmp_path / "s.yaml").write_text(SWEEP)
    root = tmp_path / "root"
    result = runner.invoke(app, ["sweep", str(tmp_path / "s.yaml"), "--out", str(root)])
    assert result.exit_code == 130, result.output
    assert "interrupted (Ctrl-C): the finished points are kept" in result.output
    assert "[2/2]" not in result.output and "wrote" not in result.output
    assert not [p for p in root.iterdir() if p.name.startswith("p0")]
    # a later command starts afresh (the request was this command's)
    monkeypatch.setattr(
        experiments._run, "run_study", lambda cfg, folder, **kw: fake_run(cfg, folder)
    )
    assert runner.invoke(app, ["run", str(tiny), "--out", str(out)]).exit_code == 0


def test_tune_refusals_and_ctrl_c_are_said_as_for_run(tmp_path, monkeypatch):
    """`tune`: an --out the tool may not replace is refused with exit 2 before any work;
    Ctrl-C exits 130 with a message."""
    import experiments.cli as cli

    tune_cfg = ROOT / "configs" / "tune_case2.yaml"
    user = tmp_path / "userdir"
    user.mkdir()
    (user / "thesis.tex").write_text("mine")
    calls = []
    monkeypatch.setattr(cli, "run_tune", lambda *a, **k: calls.append(1) or {})
    result = runner.invoke(app, ["tune", str(tune_cfg), "--out", str(user), "--force"])
    assert result.exit_code == 2 and "not a result folder of cdpr-mc" in result.output
    assert calls == [] and (user / "thesis.tex").read_text() == "mine"

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "run_tune", interrupted)
    out = tmp_path / "t"
    result = runner.invoke(app, ["tune", str(tune_cfg), "--out", str(out)])
    assert result.exit_code == 130 and "interrupted (Ctrl-C): nothing was written" in result.output
    assert not out.exists() and not list(tmp_path.glob(".tmp-*"))


# ------------------------------------------------------------------ locks and temporaries

HOLDER = """\
import sys, time
from experiments._lock import folder_lock
with folder_lock(sys.argv[1]):
    print("held", flush=True)
    time.sleep(60)
"""


@pytest.fixture
def holder(tmp_path):
    """A process that holds the lock of tmp_path/out."""
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(tmp_path / "out")],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "held"
    yield proc
    proc.kill()
    proc.wait()
    proc.stdout.close()


def test_a_second_writer_is_refused_naming_the_holder(tmp_path, holder, tiny):
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(tiny), "--out", str(out)])
    assert result.exit_code == 2
    assert f"in use by process {holder.pid}" in result.output
    with pytest.raises(LockedError, match=f"process {holder.pid}"):
        run_sweep(*_sweep_args(tmp_path), out, fake_run, echo=lambda s: None)
    assert not out.exists()


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_stale_lock_and_temporaries_of_a_killed_run_are_cleared(tmp_path):
    out = tmp_path / "out"
    pid = _dead_pid()
    lock_path(out).write_text(json.dumps({"pid": pid, "host": "h", "command": "cdpr-mc run"}))
    killed = tmp_path / f".tmp-other-{pid}"  # what a run killed with -9 leaves
    killed.mkdir()
    _safety.write_owner(killed)
    marker = json.loads((killed / ".cdpr-mc").read_text())
    (killed / ".cdpr-mc").write_text(json.dumps({**marker, "pid": pid, "process_start": None}))
    lines = []
    run_into(out, fake_result, echo=lines.append)
    assert any(f"cleared the stale lock of process {pid}" in s for s in lines)
    assert any(f"removed {killed}" in s for s in lines) and not killed.exists()
    assert _safety.is_complete_result(out) and not lock_path(out).exists()


def test_lock_in_this_process_is_exclusive_and_released(tmp_path):
    with folder_lock(tmp_path / "x"):
        with pytest.raises(LockedError, match=f"process {os.getpid()}"):
            with folder_lock(tmp_path / "x"):
                pass
    with folder_lock(tmp_path / "x"):
        pass


def test_stale_temporaries_only_of_dead_processes_are_removed(tmp_path):
    dead, live = tmp_path / ".tmp-a-1", tmp_path / ".tmp-a-2"
    for p in (dead, live):
        p.mkdir()
        _safety.write_owner(p)
    marker = json.loads((dead / ".cdpr-mc").read_text())
    marker.update(pid=_dead_pid(), process_start=None)
    (dead / ".cdpr-mc").write_text(json.dumps(marker))
    mine = tmp_path / ".tmp-mine"  # the user's: no marker
    mine.mkdir()
    removed = _safety.clean_stale_tmp(tmp_path)
    assert removed == [dead]
    assert live.is_dir() and mine.is_dir()  # a running process's, the user's


# ------------------------------------------------------------------ sweeps


SWEEP = GOOD.replace(
    "  stiffness: {kind: nominal}\n",
    "  stiffness: {kind: nominal}\n"
    "  measurement_error: {distribution: uniform, low: -0.02, high: 0.1, unit: mm}\n",
) + (
    "montecarlo: {samples: 4, seed: 1, chunk_steps: 10}\n"
    "sweep:\n  grid:\n    uncertainty.measurement_error.low: [-0.02, 0.02]\n"
)


def _sweep_args(tmp_path, text=SWEEP, name="s.yaml"):
    path = tmp_path / name
    path.write_text(text)
    config = experiments.load_config(path, workspace=False)
    return config, yaml.safe_load(text)


def test_point_names_keep_signs_and_precision():
    pts = experiments.expand_sweep({"uncertainty.measurement_error.low": [-0.02, 0.02]}, {})
    assert [p.name for p in pts] == ["p000_low=-0.02", "p001_low=0.02"]
    pts = experiments.expand_sweep({"a.x": [0.1234567891, 1e-10, 3.0]}, {})
    assert [p.name for p in pts] == ["p000_x=0.1234567891", "p001_x=1e-10", "p002_x=3"]
    pts = experiments.expand_sweep({"robot.stiffness": [[-1.5, 2.0]]}, {})
    assert pts[0].name == "p000_stiffness=-1.5,2"


def test_sweep_refuses_folders_that_are_not_its_roots(tmp_path):
    config, raw = _sweep_args(tmp_path)
    user = tmp_path / "user"
    (user / ".tmp-mine").mkdir(parents=True)
    (user / "thesis.tex").write_text("x")
    before = snapshot(user)
    with pytest.raises(_safety.FolderError, match="not a sweep root"):
        run_sweep(config, raw, user, fake_run, echo=lambda s: None)
    assert snapshot(user) == before and (user / ".tmp-mine").is_dir()
    mc = published(tmp_path, "mc")
    before = snapshot(mc)
    result = runner.invoke(app, ["sweep", str(tmp_path / "s.yaml"), "--out", str(mc)])
    assert result.exit_code == 2 and "holds a cdpr-mc run result, not a sweep" in result.output
    assert snapshot(mc) == before


def test_changed_base_config_is_refused_naming_fields_or_recomputed(tmp_path):
    config, raw = _sweep_args(tmp_path)
    root = tmp_path / "root"
    (root / ".tmp-users").mkdir(parents=True)  # not the tool's: kept
    _safety.write_owner(root, kind="sweep")
    run_sweep(config, raw, root, fake_run, echo=lambda s: None)
    assert (root / ".tmp-users").is_dir() and _safety.read_complete(root)["kind"] == "sweep"
    keys = [e["key"] for e in json.loads((root / "manifest.json").read_text())["points"]]
    assert len(set(keys)) == 2
    calls = []

    def counting(cfg, folder):
        calls.append(cfg.montecarlo.samples)
        return fake_run(cfg, folder)

    run_sweep(config, raw, root, counting, echo=lambda s: None)
    assert calls == []  # unchanged: skipped
    for old, new, field in (
        ("samples: 4", "samples: 8", "montecarlo.samples: 4 -> 8"),
        ("seed: 1", "seed: 2", "montecarlo.seed: 1 -> 2"),
        ("high: 0.1", "high: 0.2", "uncertainty.measurement_error.high: 0.1 -> 0.2"),
    ):
        cfg2, raw2 = _sweep_args(tmp_path, SWEEP.replace(old, new), "s2.yaml")
        before = snapshot(root)
        with pytest.raises(StaleSweepError) as info:
            run_sweep(cfg2, raw2, root, counting, echo=lambda s: None)
        assert field in str(info.value) and "p000_low=-0.02" in str(info.value)
        assert snapshot(root) == before and calls == []
    run_sweep(cfg2, raw2, root, counting, recompute=True, echo=lambda s: None)
    assert calls == [4, 4]
    point = json.loads((root / "p001_low=0.02" / "point.json").read_text())
    assert point["config"]["uncertainty"]["measurement_error"]["high"] == 0.2
    manifest = json.loads((root / "manifest.json").read_text())
    assert manifest["config"]["uncertainty"]["measurement_error"]["high"] == 0.2


def test_report_of_a_sweep_root_only_when_finished(tmp_path):
    config, raw = _sweep_args(tmp_path)
    root = tmp_path / "root"
    run_sweep(config, raw, root, fake_run, echo=lambda s: None)
    result = runner.invoke(app, ["report", str(root)])
    assert result.exit_code == 0, result.output
    page = (root / "report.html").read_text()
    assert page.index("<h2>Finding</h2>") < page.index("<h2>Points</h2>") < page.index("<details>")
    assert "2 points, 2 complete" in page
    (root / "_COMPLETE").unlink()  # as while a sweep runs, or after one was interrupted
    assert runner.invoke(app, ["report", str(root)]).exit_code == 2


def test_a_sweep_roots_inventory_holds_only_the_tools_files(tmp_path):
    """A user's files in a sweep root stay out of its inventory (so no later command takes
    them for the tool's); the report's files join it, and a rerun does not call the
    report's figures folder foreign."""
    config, raw = _sweep_args(tmp_path)
    root = tmp_path / "root"
    root.mkdir()
    _safety.write_owner(root, kind="sweep")
    (root / "user_notes.txt").write_text("mine")
    (root / "myanalysis").mkdir()
    (root / "myanalysis" / "a.txt").write_text("mine")
    run_sweep(config, raw, root, fake_run, echo=lambda s: None)
    files = set(_safety.read_complete(root)["files"])
    assert not {"user_notes.txt", "myanalysis/a.txt"} & files
    point = "p000_low=-0.02"
    assert {".cdpr-mc", "manifest.json", f"{point}/metrics.json", f"{point}/_COMPLETE"} <= files
    assert _safety.foreign_entries(root) == ["myanalysis/", "user_notes.txt"]
    assert runner.invoke(app, ["report", str(root)]).exit_code == 0

    def figure(tmp):  # as the report of real points writes its figures
        (tmp / "figures").mkdir(exist_ok=True)
        _store.write_json(tmp / "figures" / "points.json", {})

    _store.update_folder(root, figure)
    lines: list[str] = []
    run_sweep(config, raw, root, fake_run, echo=lines.append)
    assert "left as they are (not points of this sweep): myanalysis" in lines
    files = set(_safety.read_complete(root)["files"])
    assert {"report.md", "report.html", "figures/points.json"} <= files
    assert not {"user_notes.txt", "myanalysis/a.txt"} & files


def test_changed_robot_file_changes_the_key(tmp_path):
    from experiments._sweep import point_key

    robot = (ROOT / "configs" / "robots" / "cogiro_paper.yaml").read_text()
    (tmp_path / "r.yaml").write_text(robot)
    path = tmp_path / "a.yaml"
    path.write_text(GOOD.replace("robot: cogiro_paper", "robot: r.yaml"))
    key = point_key(experiments.load_config(path, workspace=False))
    (tmp_path / "r.yaml").write_text(robot.replace("stiffness: 1000.0", "stiffness: 1100.0"))
    assert point_key(experiments.load_config(path, workspace=False)) != key


# ------------------------------------------------------------------ certify, report


def _mc_folder(tmp_path, stand_in=None):
    cfg_path = tmp_path / "mc.yaml"
    cfg_path.write_text(MC)
    config = experiments.load_config(cfg_path, workspace=False)
    out = tmp_path / "mc"
    stand_in = stand_in or _StandIn()
    _store.publish_folder(out, lambda f: experiments._run.write_mc_result(config, f, stand_in, 0.1))
    return out


def test_certify_caps_workers_and_refuses_what_is_not_a_complete_result(tmp_path):
    out = _mc_folder(tmp_path)
    result = runner.invoke(app, ["certify", str(out), "--n-jobs", "1000"])
    assert result.exit_code == 0, result.output
    cpus = experiments._run.cpu_count()
    assert f"n_jobs = 1000 is more than the {cpus} CPU cores" in result.output
    cert = json.loads((out / "certification.json").read_text())
    assert 1 <= cert["n_jobs"] <= min(cpus, cert["verified"])
    assert "certificates.parquet" in _safety.read_complete(out)["files"]
    # a folder whose records are truncated: refused naming the file, left as it was
    text = (out / "records.jsonl").read_text()
    (out / "records.jsonl").write_text(text.rstrip("\n")[:-10])  # the last line cut short
    before = snapshot(out)
    result = runner.invoke(app, ["certify", str(out)])
    assert result.exit_code == 1 and "records.jsonl:" in result.output
    assert "not valid JSON" in result.output and snapshot(out) == before
    # a missing per-sample table: refused before anything is rewritten
    (out / "per_sample.parquet").unlink()
    before = snapshot(out)
    result = runner.invoke(app, ["certify", str(out)])
    assert result.exit_code == 2 and "per_sample.parquet missing" in result.output
    assert snapshot(out) == before


def test_certify_failure_leaves_the_folder_as_it_was(tmp_path, monkeypatch):
    import certify

    out = _mc_folder(tmp_path)

    def broken(*a, **k):
        raise RuntimeError("worker died")

    monkeypatch.setattr(certify, "certify_batch", broken)
    before = snapshot(out)
    result = runner.invoke(app, ["certify", str(out)])
    assert result.exit_code == 1 and "worker died" in result.output
    assert snapshot(out) == before and not list(tmp_path.glob(".tmp-*"))


def test_report_and_certify_never_replace_a_users_file(tmp_path):
    """A file the user put where `report` or `certify` writes (report.md, a figure, the
    certification's files), or a file where `report` makes its figures folder: refused,
    naming the entry and the folder (not its working copy), the folder unchanged. A user's
    file out of the way is kept, and stays out of the tool's inventory."""
    out = _mc_folder(tmp_path)
    cases = [
        ("report", "report.md", b"my own report"),
        ("report", "figures/error_bands.png", b"my figure"),
        ("certify", "certification.json", b'{"mine": true}'),
        ("certify", "certificates.parquet", b"my table"),
        ("report", "figures", b"a file, not a folder"),
    ]
    for verb, name, data in cases:
        folder = tmp_path / f"case-{verb}-{name.replace('/', '-')}"
        shutil.copytree(out, folder, symlinks=True)
        (folder / name).parent.mkdir(exist_ok=True)
        (folder / name).write_bytes(data)
        before = snapshot(folder)
        result = runner.invoke(app, [verb, str(folder)])
        assert result.exit_code == 2, (name, result.output)
        assert f"{folder}" in result.output and name in result.output, result.output
        assert ".tmp-" not in result.output and "nothing was changed" in result.output
        assert snapshot(folder) == before and not list(tmp_path.glob(".tmp-*"))
    (out / "my_notes.txt").write_text("mine")
    for verb in ("report", "certify"):
        result = runner.invoke(app, [verb, str(out)])
        assert result.exit_code == 0, result.output
    assert (out / "my_notes.txt").read_text() == "mine"
    assert "my_notes.txt" not in _safety.read_complete(out)["files"]
    assert "report.md" in _safety.read_complete(out)["files"]


def test_certify_keeps_a_certification_streamed_during_the_run(tmp_path):
    """A streamed certification verified every flagged step; records.jsonl keeps a few:
    `certify` refuses to replace the complete result with those few (exit 2, unchanged)."""
    out = _mc_folder(tmp_path)
    stream = {"mode": "stream", "flagged_steps": 48, "verified": 48, "records_kept": 10}
    _store.update_folder(out, lambda f: _store.write_json(f / "certification.json", stream))
    before = snapshot(out)
    result = runner.invoke(app, ["certify", str(out)])
    assert result.exit_code == 2, result.output
    assert "48 flagged steps were certified as the run computed them" in result.output
    assert "keeps only 10 of them" in result.output and "nothing was changed" in result.output
    assert snapshot(out) == before


def test_load_says_when_a_folder_is_not_a_complete_result(tmp_path):
    out = published(tmp_path)
    assert experiments.load(out).complete
    (out / "_COMPLETE").unlink()  # as an interrupted sweep root has none
    with pytest.warns(UserWarning, match="not a complete result of cdpr-mc"):
        res = experiments.load(out)
    assert not res.complete and res.metrics == {"max_position_error_m": 1e-3}
    result = runner.invoke(app, ["report", str(out)])
    assert result.exit_code == 2 and "no _COMPLETE marker: the run or sweep did not finish" in (
        result.output
    )


def test_report_refuses_folders_that_are_not_complete_results(tmp_path):
    for verb in ("report", "certify"):  # a missing folder, a file: said so, not "no manifest"
        result = runner.invoke(app, [verb, str(tmp_path / "nope")])
        assert result.exit_code == 2 and "nope: no such folder" in result.output, result.output
        (tmp_path / "afile").write_text("x")
        result = runner.invoke(app, [verb, str(tmp_path / "afile")])
        assert result.exit_code == 2 and "afile: not a folder" in result.output, result.output
    assert not (tmp_path / "nope").exists() and (tmp_path / "afile").read_text() == "x"
    hand = tmp_path / "hand"
    hand.mkdir()
    (hand / "manifest.json").write_text('{"kind": "run"}')
    result = runner.invoke(app, ["report", str(hand)])
    assert result.exit_code == 2 and "not a complete result folder of cdpr-mc" in result.output
    assert sorted(p.name for p in hand.iterdir()) == ["manifest.json"]
    out = published(tmp_path)
    (out / "_COMPLETE").unlink()
    result = runner.invoke(app, ["report", str(out)])
    assert result.exit_code == 2 and not (out / "report.html").exists()


def lost_stand_in():
    """Six samples, two lost by a fold at 0.02 s: per-sample columns and alive counts as the
    engine gives them."""
    s = _StandIn()
    lost = np.array([False, True, False, False, True, False])
    s.per_sample["lost"] = lost
    s.per_sample["lost_at_s"] = np.where(lost, 0.02, np.nan)
    s.per_sample["loss_reason"] = np.where(lost, "fold", "")
    s.per_sample["loss_distance_m"] = np.where(lost, 0.3, np.nan)
    for col in experiments._run.SCALAR_METRICS:
        s.per_sample.loc[lost, col] = np.nan
    t = s.bands["t_s"].to_numpy()
    s.bands["n_alive"] = np.where(t >= 0.02, 4, 6)
    s.flag_counts = {**s.flag_counts, "records_dropped": 4}
    return s


def test_report_opens_with_the_finding_and_counts_lost_samples(tmp_path):
    out = _mc_folder(tmp_path, lost_stand_in())
    assert runner.invoke(app, ["certify", str(out)]).exit_code == 0
    result = runner.invoke(app, ["report", str(out)])
    assert result.exit_code == 0, result.output
    page = (out / "report.html").read_text()
    finding = page.index("<h2>Finding</h2>")
    assert finding < page.index("<img") < page.index("<details>")
    assert page.index("<details>") < page.index("robot.file") < page.index("</details>")
    assert "<h1>cdpr-mc report: mc</h1>" in page  # the folder's name, not its copy's
    head = page[finding : page.index("<img")]
    assert "2 of 6 samples lost (2 fold; the first at t = 0.02 s)" in head
    assert "over the 4 samples not lost" in head
    cert = json.loads((out / "certification.json").read_text())
    assert f"{cert['verified']} were verified" in head and f"{cert['certified']} certified" in head
    assert "95 % CI" in head
    md = (out / "report.md").read_text()
    assert "\n### Samples alive over time" in md
    assert "counted but not recorded" in md and "256 per device" in md
    assert "samples alive at each instant" in md
    # the statistics are over the alive samples
    assert "| max position error (m) | " in md
    row = next(line for line in md.splitlines() if line.startswith("| max_position_error_m |"))
    assert row.split("|")[2].strip() == "4"
    # report.html, report.md and the figures are in the inventory: --force may replace it
    files = _safety.read_complete(out)["files"]
    assert {"report.html", "report.md"} <= set(files)
    assert not _safety.foreign_entries(out)


def test_error_band_figure_has_the_alive_panel(tmp_path):
    from PIL import Image

    from experiments._figures import figure_error_bands

    s = lost_stand_in()
    with_alive = figure_error_bands(s.bands, tmp_path / "a.png", 6)
    without = figure_error_bands(s.bands.drop(columns="n_alive"), tmp_path / "b.png", 6)
    with Image.open(with_alive) as a, Image.open(without) as b:
        h_alive, h_plain = a.size[1], b.size[1]
    assert h_alive > 1.2 * h_plain  # a second panel below the bands


def test_a_study_whose_samples_are_all_lost_exits_nonzero(tmp_path, monkeypatch):
    import cdpr_jax

    def all_lost(study, n, key, **kwargs):
        s = lost_stand_in()
        s.per_sample["lost"] = True
        s.per_sample["loss_reason"] = ["fold", "fold", "no_equilibrium", "fold", "fold", "start"]
        s.per_sample["lost_at_s"] = 0.01
        return s

    monkeypatch.setattr(cdpr_jax, "run_montecarlo", all_lost)
    cfg = tmp_path / "mc.yaml"
    cfg.write_text(MC)
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(cfg), "--out", str(out), "--no-progress"])
    assert result.exit_code == 1
    assert "all 6 samples lost (4 fold, 1 no_equilibrium, 1 start" in result.output
    assert "nothing was written" in result.output and not out.exists()


# ------------------------------------------------------------------ resources


def test_memory_estimate_counts_the_certification_workers(tmp_path):
    from experiments import _estimate

    text = GOOD + "montecarlo: {samples: 1000}\n"
    cfg = experiments.load_config(_write(tmp_path, text, "good.yaml"), workspace=False)
    assert not cfg.certification.enabled
    off = _estimate.extrapolate(cfg, 8, 2, None)
    assert off.memory["certification_workers"] == 0

    def with_cert(**kw):
        cc = cfg.certification.model_copy(update={"enabled": True, **kw})
        return _estimate.extrapolate(cfg.model_copy(update={"certification": cc}), 8, 2, None)

    one = with_cert(n_jobs=1)
    w1 = one.memory["certification_workers"]
    # a worker holds its imports and one chunk: more records per chunk, more memory
    assert 100 * 2**20 < w1 < 1 * 2**30
    assert with_cert(n_jobs=1, chunk_size=1024).memory["certification_workers"] < w1
    if certify._batch.cpu_count() >= 2:
        assert with_cert(n_jobs=2).memory["certification_workers"] == 2 * w1
    assert one.total_bytes - off.total_bytes == w1 + (
        one.memory["this_process_now"] - off.memory["this_process_now"]
    )
    assert any("certification workers" in line for line in one.lines())


def test_memory_estimate_refuses_what_does_not_fit(tmp_path, monkeypatch):
    from experiments import _estimate

    monkeypatch.setattr(_estimate, "machine_memory", lambda: (16 * 2**30, 8 * 2**30))
    # 1e7 samples x 60 s: the band rows of one chunk alone are 1e4 times those of 1e3
    long = GOOD.replace("duration: 0.05", "duration: 60.0") + "montecarlo: {samples: 1000}\n"
    small = experiments.load_config(_write(tmp_path, long, "long.yaml"), workspace=False)
    fits = _estimate.extrapolate(small, 8, 2, None)
    _estimate.check_memory(fits)
    mc = small.montecarlo.model_copy(update={"samples": 10**7})
    est = _estimate.extrapolate(small.model_copy(update={"montecarlo": mc}), 8, 2, None)
    rows = est.memory["band_rows_of_a_chunk"]
    assert rows == pytest.approx(1e4 * fits.memory["band_rows_of_a_chunk"], rel=1e-12)
    with pytest.raises(_estimate.ResourceError, match="more than this machine's 16 GiB"):
        _estimate.check_memory(est)
    # through the CLI: refused at once, with the estimate, before anything runs
    big = _write(tmp_path, GOOD + "montecarlo: {samples: 10000000}\n", "big.yaml")
    out = tmp_path / "out"
    for args in (["validate", str(big), "--no-workspace"], ["run", str(big), "--out", str(out)]):
        result = runner.invoke(app, args)
        assert result.exit_code == 2
        assert f"{big}:14: montecarlo.samples" in result.output
        assert "more than this machine's 16 GiB" in result.output
    assert not out.exists()


def _write(tmp_path, text, name):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.skipif(
    not hasattr(__import__("cdpr_jax"), "run_montecarlo"), reason="no Monte-Carlo engine"
)
def test_dry_run_prints_the_estimate_and_writes_nothing(tmp_path):
    # the configuration of test_mc_study_with_events_end_to_end: its compiled programs are
    # reused when both run in one process
    cfg = _write(tmp_path, MC.replace("unit: mm", "unit: m"), "mc.yaml")
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(cfg), "--out", str(out), "--dry-run"])
    assert result.exit_code == 0, result.output
    assert "memory: about" in result.output and "time: about" in result.output
    assert "sample-steps/s measured on 6 samples x 50 steps" in result.output
    assert "dry run: nothing was written" in result.output
    assert not out.exists() and not list(tmp_path.glob(".*"))


def test_record_cap_is_documented():
    doc = (ROOT / "docs" / "experiments.md").read_text()
    assert "256" in doc and "records_dropped" in doc


@pytest.mark.skipif(
    not any(
        os.access(os.path.join(d, n), os.X_OK)
        for d in os.environ.get("PATH", "").split(os.pathsep)
        for n in ("chromium", "chromium-browser", "google-chrome")
    ),
    reason="no Chromium on this machine",
)
def test_report_in_a_headless_browser(tmp_path):
    from PIL import Image

    out = _mc_folder(tmp_path, lost_stand_in())
    assert runner.invoke(app, ["report", str(out)]).exit_code == 0
    shot = tmp_path / "shot.png"
    script = ROOT / "benchmarks" / "report_screenshot.py"
    done = subprocess.run(
        [sys.executable, str(script), str(out / "report.html"), str(shot)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    with Image.open(shot) as im:
        img = np.asarray(im.convert("L"), dtype=float)
    assert img.shape == (900, 1280)
    assert img.std() > 5  # something was drawn, not a blank page


def test_sweep_names_of_the_shipped_sweeps_are_unchanged():
    cfg = experiments.load_config(ROOT / "configs" / "sweep_stiffness_spread.yaml", workspace=False)
    names = [p.name for p in experiments.expand_sweep(cfg.sweep.grid, cfg.sweep.zip)]
    assert len(set(names)) == len(names)
    assert all("=" in n and not n.endswith("=") for n in names)
