"""Streaming certification (`certify.StreamCertifier`) and the engine's record sink batches."""

from __future__ import annotations

import dataclasses
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import certify

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture(scope="module")
def mixed():
    """Real flagged steps with and without their jump, and two made wrong (end pose off by
    1e-6 m: refuted)."""
    real = certify.RecordBatch.load(DATA / "certify_case2_records.npz").take(slice(0, 20))
    jumps = certify.RecordBatch.load(DATA / "certify_case2_jumps.npz").take(slice(0, 6))
    recs = [real.record(i) for i in range(len(real))]
    for i in (3, 11):
        recs[i] = dataclasses.replace(recs[i], position_end=recs[i].position_end + 1e-6)
    return certify.RecordBatch.concat([certify.RecordBatch.from_records(recs), jumps])


def _stream(batch, cuts, **kw):
    sink = certify.StreamCertifier(**kw)
    for lo, hi in zip([0, *cuts], [*cuts, len(batch)], strict=True):
        sink(batch.take(slice(lo, hi)))
    return sink.finish()


def test_stream_equals_certify_batch_and_keeps_what_it_says(mixed):
    ref = certify.certify_batch(mixed)
    res = _stream(mixed, [5, 17], n_jobs=0, chunk_size=8, keep_certified=3, seed=7)
    assert len(res) == res.n_submitted == len(mixed)
    assert list(res.columns["status"]) == list(ref.status_names())
    assert list(res.columns["sample_id"]) == list(ref.sample_id)
    assert res.counts() == ref.counts() and res.counts()["refuted"] == 2
    assert res.counts_by_flag() == ref.counts_by_flag()
    by_s, ref_s = res.counts_by_sample(), ref.counts_by_sample()
    assert all(np.array_equal(by_s[k], ref_s[k]) for k in ref_s)
    # records: both refuted steps and a sample of 3 certified ones, sorted
    kept = res.records
    idx = np.flatnonzero(ref.status != 0)
    bad = {(int(ref.sample_id[i]), int(ref.step_index[i])) for i in idx}
    pairs = list(zip(kept.sample_id.tolist(), kept.step_index.tolist(), strict=True))
    assert bad <= set(pairs) and len(pairs) == len(bad) + 3 and pairs == sorted(pairs)
    # the sample does not depend on how the steps are cut into calls and chunks
    again = _stream(mixed, [2, 25], n_jobs=0, chunk_size=13, keep_certified=3, seed=7)
    assert again.records.sample_id.tolist() == kept.sample_id.tolist()
    assert again.records.step_index.tolist() == kept.step_index.tolist()


def test_the_kept_sample_does_not_depend_on_the_order_of_the_steps(mixed):
    """The engine hands over steps in the order of its time chunks and blocks, which
    chunk_steps and the block size change: the kept certified steps are those with the
    smallest keys of (seed, sample id, step index), whatever the order."""
    from certify._stream import step_keys

    res = _stream(mixed, [11], n_jobs=0, chunk_size=5, keep_certified=4, seed=3)
    backwards = mixed.take(np.arange(len(mixed))[::-1])
    again = _stream(backwards, [4, 9], n_jobs=0, chunk_size=7, keep_certified=4, seed=3)
    for k in ("sample_id", "step_index"):
        assert getattr(again.records, k).tolist() == getattr(res.records, k).tolist()
    good = res.columns["status"] == "certified"
    keys = step_keys(3, res.columns["sample_id"][good], res.columns["step_index"][good])
    want = np.argsort(keys)[:4]
    kept = set(zip(res.records.sample_id.tolist(), res.records.step_index.tolist(), strict=True))
    ids, steps = res.columns["sample_id"][good][want], res.columns["step_index"][good][want]
    assert {(int(i), int(j)) for i, j in zip(ids, steps, strict=True)} <= kept
    other = _stream(mixed, [11], n_jobs=0, chunk_size=5, keep_certified=4, seed=4)
    assert other.records.step_index.tolist() != res.records.step_index.tolist()


def test_step_keys_are_distinct_and_uniform():
    from certify._stream import step_keys

    ids, steps = np.divmod(np.arange(200_000), 500)
    keys = step_keys(0, ids, steps)
    assert keys.dtype == np.uint64 and np.unique(keys).size == keys.size
    u = (keys >> np.uint64(11)).astype(np.float64) / 2.0**53
    # 200,000 uniform draws: mean 1/2 and variance 1/12 within 5 standard errors
    assert abs(u.mean() - 0.5) < 5 * np.sqrt(1 / 12 / u.size)
    assert abs(u.var() - 1 / 12) < 5 * np.sqrt(1 / 180 / u.size)
    assert np.array_equal(step_keys(0, ids[:7], steps[:7]), keys[:7])  # a function of its inputs
    assert not np.array_equal(step_keys(1, ids, steps), keys)
    with pytest.raises(ValueError, match="step_keys"):
        step_keys(0, [2**32], [0])


def _assert_same(inline, got):
    """Two StreamResults with the same kept columns (all but the times) and records."""
    for k, v in inline.columns.items():
        if k != "time_s":
            w = got.columns[k]
            same = (
                np.array_equal(v, w, equal_nan=True) if v.dtype.kind == "f" else list(v) == list(w)
            )
            assert same, k
    for k in ("sample_id", "step_index"):
        assert getattr(got.records, k).tolist() == getattr(inline.records, k).tolist(), k


def test_stream_in_worker_processes_equals_inline(mixed):
    inline = _stream(mixed, [9], n_jobs=0, chunk_size=13, keep_certified=2)
    workers = _stream(mixed, [9], n_jobs=2, chunk_size=13, keep_certified=2, max_pending=1)
    assert 1 <= workers.n_jobs <= 2
    _assert_same(inline, workers)


def test_workers_run_one_blas_thread_unless_the_user_set_a_count(monkeypatch):
    """The workers are the parallelism: each starts with OpenBLAS / MKL / OpenMP at one
    thread, except where the user's environment names a count (kept)."""
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")
    sink = certify.StreamCertifier(n_jobs=1)
    pool = sink._pool()
    try:
        seen = {
            v: pool.submit(os.getenv, v).result()
            for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
        }
    finally:
        pool.shutdown()
    assert seen == {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "3"}
    assert "OPENBLAS_NUM_THREADS" not in os.environ  # the caller's own environment is left alone


class _CountingExecutor:
    """An executor of the caller's (as a Dask cluster's is): threads, a worker count that
    grows after the first two submissions (workers arriving), and at each submission the
    number of earlier tasks whose result was not yet taken."""

    def __init__(self):
        self.pool = ThreadPoolExecutor(max_workers=3)
        self.outstanding: list[int] = []
        self.taken = 0

    def workers(self) -> int:
        return 1 if len(self.outstanding) < 2 else 3

    def submit(self, fn, *args):
        self.outstanding.append(len(self.outstanding) - self.taken)
        return _Taken(self, self.pool.submit(fn, *args))


class _Taken:
    def __init__(self, ex, fut):
        self.ex, self.fut = ex, fut

    def result(self):
        self.ex.taken += 1
        return self.fut.result()

    def cancel(self):
        return self.fut.cancel()


def test_stream_on_an_executor_of_the_callers_equals_inline(mixed):
    """The same results as inline whatever runs the chunks; at most twice the workers (as
    counted at each submission) in flight; the executor stays open after finish."""
    inline = _stream(mixed, [9], n_jobs=0, chunk_size=3, keep_certified=2)
    ex = _CountingExecutor()
    got = _stream(mixed, [9], n_jobs=0, executor=ex, chunk_size=3, keep_certified=2)
    # 9 + 17 steps in chunks of at most 3: 3 + 6 tasks; in flight before each: below 2 x 1
    # for the first two submissions, then below 2 x 3
    assert ex.outstanding == [0, 1, 2, 3, 4, 5, 5, 5, 5]
    assert got.n_jobs == 3  # the most workers seen
    _assert_same(inline, got)
    assert ex.pool.submit(int, "4").result() == 4  # not shut down
    ex.pool.shutdown()
    with pytest.raises(TypeError, match="executor"):
        certify.StreamCertifier(executor=object())


def test_stream_on_a_local_dask_cluster_equals_inline(mixed):
    """A Dask client as the executor (`experiments._cluster.ClientExecutor`: what `cdpr-mc
    run --cluster` streams the flagged steps to): the same columns and kept records as in
    this process, the cluster's workers counted, the client left open."""
    from experiments._cluster import ClientExecutor, open_cluster  # Dask

    inline = _stream(mixed, [7], n_jobs=0, chunk_size=4, keep_certified=3, seed=5)
    with open_cluster("local:2") as client:
        got = _stream(
            mixed, [7], executor=ClientExecutor(client), chunk_size=4, keep_certified=3, seed=5
        )
        assert got.n_jobs == 2
        assert client.submit(int, "7", pure=False).result() == 7  # still open
    assert got.counts() == inline.counts() and got.counts()["refuted"] == 2
    _assert_same(inline, got)


def test_stream_refuses_bad_options_and_late_batches(mixed):
    with pytest.raises(ValueError, match="chunk_size"):
        certify.StreamCertifier(chunk_size=0)
    with pytest.raises(ValueError, match="keep_certified"):
        certify.StreamCertifier(keep_certified=-1)
    sink = certify.StreamCertifier(n_jobs=0)
    empty = sink.finish()
    assert len(empty) == 0 and empty.records is None and empty.counts()["certified"] == 0
    with pytest.raises(RuntimeError, match="finish"):
        sink(mixed)


def test_engine_sink_batch_equals_its_records():
    """The sink's RecordBatch of one block's buffer holds the rows `_take_records` makes
    StepRecords of (valid rows of real samples, each (sample, step) once, in order)."""
    import cdpr_jax.engine.montecarlo as mc
    from cdpr_jax.engine.montecarlo import _record_batch, _take_records

    src = certify.RecordBatch.load(DATA / "certify_case2_jumps.npz")
    n, m = len(src), src.n_cables
    rows = list(range(n)) + [2, 4]  # two duplicated (sample, step) pairs
    rows += [0, 1]  # and two rows past the valid ones
    valid = np.array([True] * (n + 2) + [False, False])
    sample = src.sample_id[rows].copy()
    sample[5] = 10_000  # a padding sample (id >= n_samples): left out
    dt2, u = float(src.dt[0]), float(src.time_constant[0, 0])
    buf = mc.FlaggedRows(
        valid=valid,
        step=src.step_index[rows],
        sample=sample,
        flags=src.flags[rows],
        rec=mc.ReplayFields(**{k: getattr(src, k)[rows] for k in mc.ReplayFields._fields}),
    )
    robot = SimpleNamespace(
        exit_points=src.exit_points, platform_points=src.platform_points, mass=src.mass,
        centre_of_mass=src.centre_of_mass, gravity=src.gravity, n_cables=m,
    )  # fmt: skip
    import cdpr_jax

    settings = cdpr_jax.ControllerSettings.build(dt2=dt2, time_constant=u, duration=0.01)
    stiff = np.zeros((10_000, m))
    stiff[src.sample_id] = src.stiffness
    model = SimpleNamespace(distribution="uniform", mode="fresh", location="encoder")
    study = SimpleNamespace(error_model=model)
    jumps = mc.real_length_jumps(study.error_model)
    assert jumps
    recs: list = []
    _take_records(buf, recs, 10**6, robot, settings, stiff, 10_000, certify.StepRecord, jumps)
    got = _record_batch(buf, robot, settings, stiff, 10_000, study)
    assert len(got) == len(recs) == n - 1
    for i, r in enumerate(recs):
        g = got.record(i)
        for f in dataclasses.fields(certify.StepRecord):
            a, b = getattr(g, f.name), getattr(r, f.name)
            if a is None or b is None:
                assert a is None and b is None, f.name
            else:
                assert np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True), f.name
