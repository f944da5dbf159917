"""Scale-out: the --cluster option (Dask), sweeps and certification on a local cluster, and
one study over two processes with jax.distributed (CPU, loopback only)."""

from __future__ import annotations

import functools
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml

import experiments
from experiments import load_config, run_sweep
from experiments._cluster import ClusterSpecError, open_cluster, parse_cluster
from experiments._distributed import LaunchError, launch_from_options, slice_plan
from experiments._run import run_study
from experiments._sweep import point_key

from .test_config import GOOD

ROOT = Path(__file__).resolve().parents[2]

# a tiny Monte-Carlo study: 6 samples x 50 inner periods in 2 time chunks of 25 (one chunk
# program), bands every 5 periods, traces of samples 0 and 4, measurement errors of 10 cm
# so that steps are flagged
MC = GOOD.replace(
    "  stiffness: {kind: nominal}\n",
    "  stiffness: {kind: uniform_pct, fraction: 0.05}\n"
    "  measurement_error: {distribution: uniform, low: -0.01, high: 0.1, unit: m}\n",
) + (
    "montecarlo: {samples: 6, seed: 3, chunk_steps: 25, band_stride: 5, trace_samples: [4, 0],"
    " record_capacity: 40}\n"
    "outputs: {figures: false}\n"
)
SWEEP = MC + (
    "sweep:\n  grid:\n    uncertainty.stiffness.fraction: [0.02, 0.05]\n"
    "    montecarlo.seed: [3, 4]\n"
)
TABLES = ("per_sample", "bands", "traces", "optimal", "summary")


# ------------------------------------------------------------------ options, checked early


def test_cluster_spec_parsing_and_errors(tmp_path):
    assert parse_cluster("local:2") == ("local", 2)
    assert parse_cluster("tcp://10.0.0.1:8786") == ("address", "tcp://10.0.0.1:8786")
    for bad in ("local:0", "local:x", "local"):
        with pytest.raises(ClusterSpecError, match="local:N"):
            parse_cluster(bad)
    with pytest.raises(ClusterSpecError, match=r"'big' is not .*\(none in this config\)"):
        parse_cluster("big")
    path = tmp_path / "c.yaml"
    path.write_text(
        GOOD + "clusters:\n  big: {kind: slurm, cores: 8, memory: 16GB, queue: normal}\n"
    )
    cfg = load_config(path, workspace=False)
    kind, (name, section) = parse_cluster("big", cfg.clusters)
    assert (kind, name, section.cores, section.queue) == ("jobqueue", "big", 8, "normal")
    with pytest.raises(ClusterSpecError, match=r"\(big\)"):
        parse_cluster("small", cfg.clusters)


def test_cluster_section_errors_name_the_field(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(GOOD + "clusters:\n  big: {kind: sge, cores: 8, memory: lots}\n")
    with pytest.raises(experiments.ConfigError) as info:
        load_config(path, workspace=False)
    text = str(info.value)
    assert "clusters.big.kind" in text and "clusters.big.memory" in text


def test_clusters_section_does_not_change_point_keys(tmp_path):
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text(GOOD)
    b.write_text(GOOD + "clusters:\n  big: {kind: pbs, cores: 4, memory: 8GB}\n")
    ka = point_key(load_config(a, workspace=False))
    assert ka == point_key(load_config(b, workspace=False))


def test_launch_options():
    assert launch_from_options(None, None, None) is None  # one process, as before
    assert launch_from_options("h:1", 1, 0) is None
    got = launch_from_options("127.0.0.1:1234", 2, 1)
    assert (got.method, got.num_processes, got.process_id) == ("explicit", 2, 1)
    with pytest.raises(LaunchError, match="--num-processes, --process-id: missing"):
        launch_from_options("h:1", None, None)
    with pytest.raises(LaunchError, match="--process-id: must be in 0 .. 1"):
        launch_from_options("h:1", 2, 2)
    with pytest.raises(LaunchError, match="--coordinator: HOST:PORT"):
        launch_from_options("h", 2, 0)
    with pytest.raises(LaunchError, match="no multi-process launcher"):
        launch_from_options(None, None, None, distributed="on")


def test_slice_plan_whole_blocks_in_order():
    per, slices = slice_plan(10, [1, 3])
    assert per == 3 and slices == [(0, 3), (3, 7)]
    per, slices = slice_plan(1000, [2, 2])
    assert per == 250 and slices == [(0, 500), (500, 500)]
    with pytest.raises(LaunchError, match="fewer than the 4 processes"):
        slice_plan(6, [1, 1, 1, 1])


def test_cli_refuses_a_bad_cluster_before_any_work(tmp_path):
    from typer.testing import CliRunner

    from experiments.cli import app

    cfg = tmp_path / "s.yaml"
    cfg.write_text(SWEEP)
    out = tmp_path / "out"
    for cmd in ("sweep", "run"):
        args = [cmd, str(cfg), "--out", str(out), "--cluster", "local:0"]
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 2 and "local:N needs a number of workers" in res.output
    res = CliRunner().invoke(app, ["certify", str(out), "--cluster", "local:2", "--n-jobs", "2"])
    assert res.exit_code == 2 and "--n-jobs: not with --cluster" in res.output
    res = CliRunner().invoke(app, ["sweep", str(cfg), "--out", str(out), "--retries", "2"])
    assert res.exit_code == 2 and "--retries: only with --cluster" in res.output
    assert not out.exists()


def _section(tmp_path, text: str):
    path = tmp_path / "c.yaml"
    path.write_text(GOOD + "clusters:\n" + text)
    return load_config(path, workspace=False)


@pytest.mark.parametrize(
    ("kind", "expected"),
    [
        (
            "slurm",
            [
                "#SBATCH -p normal",
                "#SBATCH -A proj7",
                "#SBATCH -t 02:29:30",
                "#SBATCH --cpus-per-task=8",
                "#SBATCH --mem=15G",
                "#SBATCH --exclusive",
            ],
        ),
        (
            "pbs",
            [
                "#PBS -q normal",
                "#PBS -A proj7",
                "#PBS -l walltime=02:29:30",
                "#PBS -l select=1:ncpus=8:mem=15GB",
                "#PBS --exclusive",
            ],
        ),
        (
            "lsf",
            [
                "#BSUB -q normal",
                '#BSUB -P "proj7"',
                "#BSUB -W 02:30",  # LSF's [hours:]minutes
                "#BSUB -M 16000000",
                "#BSUB -n 8",
                "#BSUB --exclusive",
            ],
        ),
    ],
)
def test_a_jobqueue_section_becomes_the_batch_job_script(tmp_path, kind, expected):
    """What dask-jobqueue would submit for a config section (built, never submitted: there
    is no batch system here): the section's resources as the batch system's directives,
    the prologue before the workers, one thread per worker process."""
    from experiments._cluster import _jobqueue_cluster

    cfg = _section(
        tmp_path,
        f"  big: {{kind: {kind}, cores: 8, memory: 16GB, walltime: '02:29:30', queue: normal,"
        " account: proj7, processes: 2, jobs: 3, job_extra_directives: ['--exclusive'],"
        " job_script_prologue: ['export CDPR_JAX_CACHE_DIR=/shared/jax']}\n",
    )
    cluster = _jobqueue_cluster("big", cfg.clusters["big"], submit=False)
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    lines = [line.strip() for line in script.splitlines()]
    for directive in expected:
        assert directive in lines, (directive, script)
    prologue = lines.index("export CDPR_JAX_CACHE_DIR=/shared/jax")
    worker = next(i for i, line in enumerate(lines) if "distributed.cli.dask_worker" in line)
    assert prologue < worker
    command = lines[worker]
    assert "--nworkers 2" in command and "--nthreads 1" in command, command
    # dask-jobqueue writes --nthreads cores/processes first; the worker's argument parser
    # keeps the last one given, ours: one thread per worker process
    words = command.split()
    last = len(words) - 1 - words[::-1].index("--nthreads")
    assert words[last + 1] == "1", command
    assert "--memory-limit 7.45GiB" in command, command  # 16 GB over 2 worker processes


def test_an_interface_this_machine_lacks(tmp_path, monkeypatch):
    """`interface: ib0` on a machine without ib0: its job script can still be read (the
    workers' command names it, the scheduler takes this machine's default); a submission
    is refused before any work, naming the field and this machine's interfaces."""
    from experiments import _cluster

    cfg = _section(tmp_path, "  big: {kind: slurm, cores: 8, memory: 16GB, interface: nope0}\n")
    cluster = _cluster._jobqueue_cluster("big", cfg.clusters["big"], submit=False)
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    assert "--interface nope0" in script, script
    monkeypatch.setattr(_cluster, "check_submit_command", lambda name, cfg: None)
    with pytest.raises(ClusterSpecError, match=r"clusters\.big\.interface is 'nope0'") as err:
        _cluster._jobqueue_cluster("big", cfg.clusters["big"])
    assert ", ".join(_cluster._interfaces()) in str(err.value)


def test_a_jobqueue_cluster_without_its_batch_system_is_refused_before_any_work(
    tmp_path, monkeypatch
):
    from typer.testing import CliRunner

    from experiments._cluster import check_submit_command
    from experiments.cli import app

    monkeypatch.setenv("PATH", str(tmp_path / "no-batch-system"))
    cfg = _section(tmp_path, "  big: {kind: slurm, cores: 8, memory: 16GB}\n")
    with pytest.raises(ClusterSpecError, match=r"'sbatch' is not on PATH"):
        check_submit_command("big", cfg.clusters["big"])
    path = tmp_path / "s.yaml"
    path.write_text(SWEEP + "clusters:\n  big: {kind: slurm, cores: 8, memory: 16GB}\n")
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["sweep", str(path), "--out", str(out), "--cluster", "big"])
    assert res.exit_code == 2, res.output
    assert "clusters.big.kind is slurm" in res.output and "'sbatch'" in res.output
    assert not out.exists()


# ------------------------------------------------------------------ sweeps on a local cluster


def _stand_in(cfg, folder, *, flag: str | None = None):
    """A point's run without JAX: files made from the point's config; with ``flag``, the
    worker process of the point seed 4 / fraction 0.05 dies once in the middle (a file
    written, the markers not yet)."""
    (folder / "manifest.json").write_text(json.dumps({"kind": "run"}))
    values = {"fraction": cfg.uncertainty.stiffness.fraction, "seed": cfg.montecarlo.seed}
    (folder / "metrics.json").write_text(json.dumps(values))
    mine = values == {"fraction": 0.05, "seed": 4}
    if flag is not None and mine and not os.path.exists(flag):
        Path(flag).write_text(str(os.getpid()))
        os._exit(1)
    return values


def test_sweep_mechanics_on_a_local_cluster(tmp_path):
    """Futures, publication by the workers, a worker killed in the middle of a point (its
    nanny restarts it, the point runs again), resume: with a stand-in point runner."""
    path = tmp_path / "s.yaml"
    path.write_text(SWEEP)
    cfg = load_config(path, workspace=False)
    raw = yaml.safe_load(path.read_text())
    serial, out, flag = tmp_path / "serial", tmp_path / "cluster", tmp_path / "died"
    run_sweep(cfg, raw, serial, _stand_in, echo=lambda s: None)
    with open_cluster("local:2") as client:
        lines = []
        run = functools.partial(_stand_in, flag=str(flag))
        manifest = run_sweep(cfg, raw, out, run, echo=lines.append, client=client)
        assert flag.is_file()  # a worker died in the middle of a point
        assert not any(flag.read_text() in p.name for p in out.iterdir())
        assert not list(out.glob(".tmp-*"))
        assert sum("submitted" in s for s in lines) == 4
        assert [e["status"] for e in manifest["points"]] == ["complete"] * 4
        for p in sorted(serial.glob("p*")):
            for f in ("metrics.json", "point.json"):
                assert (p / f).read_text() == (out / p.name / f).read_text()
            assert (out / p.name / "_COMPLETE").is_file()
        sa = json.loads((serial / "manifest.json").read_text())["points"]
        sb = json.loads((out / "manifest.json").read_text())["points"]
        assert [e["summary"] for e in sa] == [e["summary"] for e in sb]
        # a rerun skips every finished point
        lines.clear()
        run_sweep(cfg, raw, out, _stand_in, echo=lines.append, client=client)
        assert sum("skipped" in s for s in lines) == 4
        assert not any("submitted" in s for s in lines)


def _tables(folder: Path) -> dict:
    res = experiments.load(folder)
    return {name: res[name] for name in TABLES}


def _assert_same_points(serial: Path, other: Path) -> None:
    names = sorted(p.name for p in serial.iterdir() if p.name.startswith("p"))
    assert names == sorted(p.name for p in other.iterdir() if p.name.startswith("p"))
    assert len(names) == 4
    for name in names:
        a, b = _tables(serial / name), _tables(other / name)
        for t in TABLES:
            pd.testing.assert_frame_equal(a[t], b[t], check_exact=True, obj=f"{name}/{t}")
        ra = (serial / name / "records.jsonl").read_text()
        assert ra == (other / name / "records.jsonl").read_text()
        ma = json.loads((serial / name / "manifest.json").read_text())
        mb = json.loads((other / name / "manifest.json").read_text())
        assert ma["flag_counts"] == mb["flag_counts"]
        assert (serial / name / "point.json").read_text() == (
            other / name / "point.json"
        ).read_text()
    sa = json.loads((serial / "manifest.json").read_text())["points"]
    sb = json.loads((other / "manifest.json").read_text())["points"]
    assert [e["summary"] for e in sa] == [e["summary"] for e in sb]
    assert all(e["status"] == "complete" for e in sb)
    assert not list(other.glob(".tmp-*"))


def test_a_scheduler_that_does_not_answer_is_said_and_local_workers_are_capped():
    """A wrong scheduler address: a line before connecting, then a ConnectionError naming
    it after the connect timeout (not 10 minutes of silence); `local:N` beyond the CPU
    count starts one worker per core and says so."""
    import time

    lines: list[str] = []
    t0 = time.perf_counter()
    with pytest.raises(ConnectionError, match=r"tcp://127.0.0.1:1: no Dask scheduler answered"):
        with open_cluster("tcp://127.0.0.1:1", echo=lines.append, connect_timeout_s=2):
            pass
    assert time.perf_counter() - t0 < 60
    assert lines == ["connecting to the Dask scheduler at tcp://127.0.0.1:1 (up to 2 s) ..."]
    from experiments._cluster import n_workers

    cpus = os.cpu_count()
    lines.clear()
    with open_cluster(f"local:{cpus + 3}", echo=lines.append, jax_workers=False) as client:
        assert n_workers(client) == cpus
    assert (
        f"more workers than the {cpus} CPU cores of this machine; {cpus} are started" in (lines[0])
    )


@pytest.fixture(scope="module")
def sweep_setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cluster")
    path = tmp / "s.yaml"
    path.write_text(SWEEP)
    cfg = load_config(path, workspace=False)
    raw = yaml.safe_load(path.read_text())
    serial = tmp / "serial"
    run = functools.partial(run_study, progress=False)
    run_sweep(cfg, raw, serial, run, echo=lambda s: None)
    return tmp, cfg, raw, serial


@pytest.fixture(scope="module")
def local2():
    with open_cluster("local:2") as client:
        yield client


def _die_once(cfg, folder, *, flag: str, point_seed: int, fraction: float):
    """A point's run that kills its worker process once, in the middle of the point (its
    results written into the temporary folder, its markers not yet)."""
    summary = run_study(cfg, folder, progress=False)
    mine = cfg.montecarlo.seed == point_seed and cfg.uncertainty.stiffness.fraction == fraction
    if mine and not os.path.exists(flag):
        Path(flag).write_text(str(os.getpid()))
        os._exit(1)
    return summary


@pytest.mark.slow
def test_sweep_on_local_cluster_equals_serial(sweep_setup, local2):
    tmp, cfg, raw, serial = sweep_setup
    out = tmp / "local2"
    lines = []
    run = functools.partial(run_study, progress=False)
    run_sweep(cfg, raw, out, run, echo=lines.append, client=local2)
    assert sum("submitted" in s for s in lines) == 4
    assert len({s.split(" on ")[1].split(" (")[0] for s in lines if " done on " in s}) >= 1
    _assert_same_points(serial, out)
    # a rerun on the cluster skips every finished point
    lines.clear()
    run_sweep(cfg, raw, out, run, echo=lines.append, client=local2)
    assert sum("skipped" in s for s in lines) == 4 and not any("submitted" in s for s in lines)


@pytest.mark.slow
def test_worker_killed_mid_point_sweep_completes_identical(sweep_setup, local2):
    tmp, cfg, raw, serial = sweep_setup
    out = tmp / "killed"
    flag = tmp / "killed-once"
    run = functools.partial(_die_once, flag=str(flag), point_seed=4, fraction=0.05)
    run_sweep(cfg, raw, out, run, echo=lambda s: None, client=local2)
    assert flag.is_file()  # a worker did die in the middle of the point
    dead = int(flag.read_text())
    assert not any(str(dead) in p.name for p in out.iterdir())  # its temporary folder is gone
    _assert_same_points(serial, out)


@pytest.mark.slow
def test_certification_on_local_cluster_equals_serial(tmp_path, local2):
    from .test_pipeline import MC as PIPE_MC
    from .test_pipeline import _StandIn

    cfg_path = tmp_path / "mc.yaml"
    cfg_path.write_text(PIPE_MC.replace("max_steps: 2", "max_steps: 3"))
    config = load_config(cfg_path, workspace=False)
    folders = []
    for name, client in (("serial", None), ("cluster", local2)):
        out = tmp_path / name
        experiments._store.publish_folder(
            out, lambda f: experiments._run.write_mc_result(config, f, _StandIn(), 0.1)
        )
        summary = experiments._run.certify_folder(out, cluster=client, echo=lambda s: None)
        assert summary["verified"] == 3
        folders.append(out)
    a, b = (experiments.load(f)["certificates"] for f in folders)
    pd.testing.assert_frame_equal(a.drop(columns="time_s"), b.drop(columns="time_s"))


@pytest.mark.slow
def test_run_streams_every_flagged_step_to_the_cluster(tmp_path, local2):
    """`run_study(..., cluster=)` certifies every flagged step beside the simulation on the
    cluster's workers: the same certificates, counts and kept records as the loky stream."""
    cfg_path = tmp_path / "mc.yaml"
    cfg_path.write_text(MC + "certification: {enabled: true, keep_certified: 4}\n")
    config = load_config(cfg_path, workspace=False)
    lines: list[str] = []
    for name, client in (("here", None), ("cluster", local2)):
        run_study(config, tmp_path / name, progress=False, status=lines.append, cluster=client)
    assert any("on the Dask cluster's 2 worker" in s for s in lines)
    # run_study writes into the folder as given (no completion marker: the CLI publishes)
    here, there = (
        experiments.load(tmp_path / n, warn_incomplete=False) for n in ("here", "cluster")
    )
    ch, ct = (
        json.loads((tmp_path / n / "certification.json").read_text()) for n in ("here", "cluster")
    )
    flagged = here.manifest["flag_counts"]["flagged_steps"]
    assert flagged > 0 and ct["verified"] == ch["verified"] == flagged - ct["records_lost"]
    assert ct["mode"] == ch["mode"] == "stream" and ct["n_jobs"] == 2
    for key in ("certified", "refuted", "undecided", "by_flag", "unreliable_samples"):
        assert ct[key] == ch[key], key
    drop = ["time_s"]
    pd.testing.assert_frame_equal(
        here.tables["certificates"].drop(columns=drop),
        there.tables["certificates"].drop(columns=drop),
    )
    assert (tmp_path / "here" / "records.jsonl").read_text() == (
        tmp_path / "cluster" / "records.jsonl"
    ).read_text()


# ------------------------------------------------------------------ one study, two processes


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cli(args, devices: int, cache: Path):
    env = {
        **os.environ,
        "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}",
        "CDPR_JAX_CACHE_DIR": str(cache),
    }
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    cmd = [sys.executable, "-m", "experiments.cli", "run", *args, "--no-progress"]
    return subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


@pytest.mark.slow
def test_two_processes_give_the_single_process_figures(tmp_path):
    cfg = tmp_path / "mc.yaml"
    cfg.write_text(MC)
    cache = tmp_path / "jax-cache"
    # the figures of one process holding the two devices of the two processes
    one = _cli([str(cfg), "--out", str(tmp_path / "one")], 2, cache)
    port = _free_port()
    procs = [
        _cli(
            [str(cfg), "--out", str(tmp_path / "two")]
            + ["--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
            + ["--process-id", str(i)],
            1,
            cache,
        )
        for i in range(2)
    ]
    outs = [p.communicate(timeout=3600)[0] for p in (one, *procs)]
    for p, text in zip((one, *procs), outs, strict=True):
        assert p.returncode == 0, text
    assert "process 1: done; process 0 wrote" in outs[2]
    a, b = tmp_path / "one", tmp_path / "two"
    ta, tb = _tables(a), _tables(b)
    for t in TABLES:
        pd.testing.assert_frame_equal(ta[t], tb[t], check_exact=True, obj=t)
    assert len(ta["traces"]) == 2 * 50 and list(ta["traces"]["sample_id"][:1]) == [4]
    assert (a / "records.jsonl").read_text() == (b / "records.jsonl").read_text()
    ma = json.loads((a / "manifest.json").read_text())
    mb = json.loads((b / "manifest.json").read_text())
    assert ma["flag_counts"] == mb["flag_counts"] and ma["flag_counts"]["flagged_steps"] > 0
    assert mb["timings"]["processes"] == 2 and mb["timings"]["process_samples"] == [3, 3]
    assert ma["timings"]["block_size"] == mb["timings"]["block_size"] == 3
    assert not list(tmp_path.glob(".tmp-*"))


def test_merge_of_traces_and_records_follows_the_one_process_order():
    """The layout of the engine's tables (chunk by chunk, the traced samples in the order
    asked), rebuilt from per-process tables; records chunk by chunk in sample order, cut."""
    from types import SimpleNamespace

    from experiments._distributed import _merge_records, _merge_traces

    slices = [(0, 3), (3, 4)]
    chunks = [4, 4, 2]
    asked = (5, 0, 2, 5, 9)  # 9 is no sample; 5 twice

    def table(traced):
        rows = []
        for c, n_c in enumerate(chunks):
            for i in traced:
                rows += [{"sample_id": i, "t": 10 * c + k} for k in range(n_c)]
        return pd.DataFrame(rows)

    whole = table([i for i in asked if i < 7])
    parts = [
        {"traces": table([i for i in asked if f <= i < f + n]), "records": []} for f, n in slices
    ]
    got = _merge_traces(parts, slices, asked, 7, chunks)
    pd.testing.assert_frame_equal(got, whole)

    def rec(sample, step):
        return SimpleNamespace(sample_id=sample, step_index=step)

    parts[0]["records"] = [rec(0, 1), rec(2, 1), rec(1, 5), rec(0, 9)]
    parts[1]["records"] = [rec(3, 0), rec(6, 2), rec(4, 4)]
    order = [(r.sample_id, r.step_index) for r in _merge_records(parts, 4, 5)]
    assert order == [(0, 1), (2, 1), (3, 0), (6, 2), (1, 5)]
