"""Streaming certification: `RecordBatch`es certified as they come, beside their producer.

`StreamCertifier` is a record sink (for example `cdpr_jax.run_montecarlo(...,
record_sink=sink)`): each call hands it the flagged steps of one block and time chunk as a
`RecordBatch`; it splits them into chunks of at most `chunk_size` records (as few as that
allows, of equal sizes) and sends each to `certify_chunk` (the fast pass, `verify_step` for
what it leaves) in joblib loky worker processes, or to the workers of an executor the caller
gives (for example a Dask cluster's, `experiments._cluster.ClientExecutor`), while the
caller goes on. At most `max_pending` chunks are in flight: a call that would exceed it waits
for the oldest (memory is bounded by a few chunks, not by the number of steps). Results are
folded in the order of submission, so everything kept is independent of the timing of the
workers, and of where they run:

- per step, the columns of `BatchResult.columns` that certificates.parquet holds (no boxes);
- the records (a `RecordBatch`) of every refuted or undecided step, and a uniform random
  sample of `keep_certified` certified ones (each certified step gets a pseudo-random key
  from `seed` and its own sample id and step index, `step_keys`; the `keep_certified`
  smallest keys are kept, so the sample does not depend on the order the steps come in:
  the same for any chunk size, block size or device count of the simulation);
- counts by status, by flag kind and by sample (`StreamResult`).

`finish()` waits for everything and returns the `StreamResult`.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections import deque

import numpy as np

from ._batch import (
    CHUNK_SIZE,
    STATUS_NAMES,
    BatchResult,
    RecordBatch,
    certify_chunk,
    count_by_flag,
    count_by_sample,
    cpu_count,
)

# columns of BatchResult.columns() kept per step (the boxes are left out: ~50 floats a step)
KEPT_COLUMNS = (
    "sample_id",
    "step_index",
    "flags",
    "status",
    "method",
    "reason",
    "fast_reason",
    "gap",
    "position_gap",
    "rotation_gap",
    "start_gap",
    "jump_gap",
    "n_events",
    "n_jump_events",
    "jump_proof",
    "time_s",
)


@dataclasses.dataclass
class StreamResult:
    """What a `StreamCertifier` kept: columns (dict of (n,) arrays, KEPT_COLUMNS, submission
    order), records (RecordBatch of the refuted / undecided steps and the sample of certified
    ones, or None), n_submitted, seconds (wall from the first submission to the end of
    `finish`), worker_seconds (sum of the per-step times), n_jobs."""

    columns: dict
    records: RecordBatch | None
    n_submitted: int
    seconds: float
    worker_seconds: float
    n_jobs: int

    def __len__(self) -> int:
        return int(len(self.columns["status"]))

    def status_codes(self) -> np.ndarray:
        names = {n: i for i, n in enumerate(STATUS_NAMES)}
        return np.array([names[s] for s in self.columns["status"]], dtype=np.int8)

    def counts(self) -> dict[str, int]:
        c = np.bincount(self.status_codes(), minlength=3)
        return {name: int(c[i]) for i, name in enumerate(STATUS_NAMES)}

    def counts_by_flag(self) -> dict[str, dict[str, int]]:
        return count_by_flag(self.status_codes(), np.asarray(self.columns["flags"]))

    def counts_by_sample(self) -> dict[str, np.ndarray]:
        return count_by_sample(self.status_codes(), np.asarray(self.columns["sample_id"]))


# The thread counts of the libraries under NumPy (OpenBLAS, MKL, OpenMP) in a worker: one.
# The workers are the parallelism; a second BLAS thread per worker only competes with the
# other workers and the simulation for the cores (measured in docs/certify.md, "Streaming").
# A count the user set is kept. (joblib's `Parallel` and Dask's nanny limit their workers'
# threads themselves; this pool is made here, so it is set here.)
WORKER_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")


def worker_env() -> dict[str, str]:
    """The environment variables a certification worker starts with: `WORKER_THREAD_VARS`
    at 1, except those already set in this process's environment (kept as they are)."""
    return {name: os.environ.get(name, "1") for name in WORKER_THREAD_VARS}


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def step_keys(seed: int, sample_id, step_index) -> np.ndarray:
    """uint64 keys of steps, a function of (seed, sample id, step index) alone: SplitMix64's
    finaliser of (sample_id << 32 | step_index) + (seed + 1) * golden ratio. It is a
    bijection of its 64-bit input, so distinct steps of one seed never share a key, and
    the keys are as good as uniform: the steps with the k smallest keys are a uniform
    random sample of k. Ids and indices must be in [0, 2**32)."""
    sample_id = np.asarray(sample_id, dtype=np.int64)
    step_index = np.asarray(step_index, dtype=np.int64)
    if sample_id.size and (
        min(sample_id.min(), step_index.min()) < 0
        or max(sample_id.max(), step_index.max()) >= 2**32
    ):
        raise ValueError("step_keys: sample ids and step indices must be in [0, 2**32)")
    offset = np.array([(seed + 1) % 2**64], dtype=np.uint64) * _GOLDEN  # wraps mod 2**64
    z = ((sample_id.astype(np.uint64) << np.uint64(32)) | step_index.astype(np.uint64)) + offset
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def _run_chunk(batch: RecordBatch, options: dict) -> BatchResult:
    return certify_chunk(batch, **options)


class StreamCertifier:
    """A record sink that certifies `RecordBatch`es in worker processes (module docstring).

    n_jobs: loky worker processes (capped at the CPU count; 0: in the caller's process, at
    each call); executor: instead of loky, an object whose ``submit(fn, *args)`` returns a
    future with ``result()`` and whose ``workers()`` says how many tasks it runs at once
    (n_jobs is then ignored; the executor is the caller's and stays open); chunk_size:
    records per task at most (default `CHUNK_SIZE`); max_pending: chunks in flight at most
    (default twice the workers: 2 n_jobs, or 2 ``executor.workers()`` at each submission, as
    a cluster's workers come and go); keep_certified: certified records kept as a sample (0:
    none); seed: of that sample; options: `certify_chunk` options (pose_tolerance,
    time_budget, fast, arb, ...).
    """

    def __init__(
        self,
        *,
        n_jobs: int = 1,
        executor=None,
        chunk_size: int = CHUNK_SIZE,
        max_pending: int | None = None,
        keep_certified: int = 1000,
        seed: int = 0,
        **options,
    ):
        if n_jobs < 0:
            raise ValueError(f"n_jobs: must be >= 0, got {n_jobs}")
        if chunk_size < 1:
            raise ValueError(f"chunk_size: must be >= 1, got {chunk_size}")
        if keep_certified < 0:
            raise ValueError(f"keep_certified: must be >= 0, got {keep_certified}")
        if executor is not None and not (
            callable(getattr(executor, "submit", None))
            and callable(getattr(executor, "workers", None))
        ):
            raise TypeError("executor: needs submit(fn, *args) and workers() methods")
        self._external = executor
        self.n_jobs = min(n_jobs, cpu_count()) if executor is None else executor.workers()
        self.chunk_size = int(chunk_size)
        self._max_pending = None if max_pending is None else max(1, int(max_pending))
        self.keep_certified = int(keep_certified)
        self.options = options
        self.seed = int(seed)
        self._pending: deque = deque()
        self._executor = None
        self._cols: list[dict] = []
        self._bad: list[RecordBatch] = []
        self._sample: RecordBatch | None = None
        self._sample_keys = np.zeros(0, dtype=np.uint64)
        self._n = 0
        self._t0: float | None = None
        self._closed = False

    # -- the sink ------------------------------------------------------------------------
    def __call__(self, batch: RecordBatch) -> None:
        if self._closed:
            raise RuntimeError("StreamCertifier: finish() was called")
        if self._t0 is None:
            self._t0 = time.perf_counter()
        for chunk in batch.chunks(self.chunk_size, balanced=True):
            self._n += len(chunk)
            if self._external is None and self.n_jobs == 0:
                self._fold(chunk, _run_chunk(chunk, self.options))
                continue
            limit = self._limit()  # once per chunk: a cluster's count is a round trip
            while len(self._pending) >= limit:
                self._collect_oldest()
            self._pending.append((chunk, self._pool().submit(_run_chunk, chunk, self.options)))

    def _limit(self) -> int:
        """Chunks in flight at most now: max_pending, or twice the workers."""
        if self._max_pending is not None:
            return self._max_pending
        if self._external is not None:
            # a cluster's workers may still be arriving: counted now, the most seen reported
            self.n_jobs = max(self.n_jobs, self._external.workers())
        return max(1, 2 * self.n_jobs)

    def finish(self) -> StreamResult:
        """Wait for every chunk; the StreamResult (the certifier takes no more batches)."""
        try:
            while self._pending:
                self._collect_oldest()
        finally:
            self._closed = True
            for _, fut in self._pending:  # left after an error: not wanted any more
                fut.cancel()
            if self._executor is not None:
                self._executor.shutdown(wait=True, kill_workers=bool(self._pending))
                self._executor = None
        cols = (
            {k: np.concatenate([c[k] for c in self._cols]) for k in KEPT_COLUMNS}
            if (self._cols)
            else {k: np.zeros(0) for k in KEPT_COLUMNS}
        )
        parts = self._bad + ([self._sample] if self._sample is not None else [])
        records = RecordBatch.concat(parts) if parts else None
        if records is not None and len(records):
            order = np.lexsort((records.step_index, records.sample_id))
            records = records.take(order)
        seconds = 0.0 if self._t0 is None else time.perf_counter() - self._t0
        return StreamResult(
            cols,
            records,
            self._n,
            seconds,
            float(np.sum(cols["time_s"])) if len(cols["time_s"]) else 0.0,
            self.n_jobs,
        )

    # -- internals -----------------------------------------------------------------------
    def _pool(self):
        if self._external is not None:
            return self._external
        if self._executor is None:
            # a pool of its own (not loky's process-wide reusable one, which joblib's
            # Parallel expects to have made itself), shut down by finish()
            from joblib.externals.loky import ProcessPoolExecutor

            self._executor = ProcessPoolExecutor(max_workers=self.n_jobs, env=worker_env())
        return self._executor

    def _collect_oldest(self) -> None:
        chunk, fut = self._pending.popleft()
        self._fold(chunk, fut.result())

    def _fold(self, chunk: RecordBatch, res: BatchResult) -> None:
        cols = res.columns()
        self._cols.append({k: np.asarray(cols[k]) for k in KEPT_COLUMNS})
        bad = res.status != STATUS_NAMES.index("certified")
        if np.any(bad):
            self._bad.append(chunk.take(np.flatnonzero(bad)))
        good = np.flatnonzero(~bad)
        if self.keep_certified and good.size:
            new = chunk.take(good)
            keys = step_keys(self.seed, new.sample_id, new.step_index)
            pool = new if self._sample is None else RecordBatch.concat([self._sample, new])
            all_keys = np.concatenate([self._sample_keys, keys])
            if len(pool) > self.keep_certified:
                sel = np.sort(np.argpartition(all_keys, self.keep_certified)[: self.keep_certified])
                pool, all_keys = pool.take(sel), all_keys[sel]
            self._sample, self._sample_keys = pool, all_keys
