"""One Monte-Carlo study over several processes with JAX's multi-process runtime.

`cdpr-mc run CONFIG --out DIR` started in N processes (``srun`` or ``mpirun``, detected by
`jax.distributed.initialize`, or a plain launch with ``--coordinator HOST:PORT
--num-processes N --process-id I``) splits the samples of the study over the global devices
(docs/scaling.md):

* The samples are cut into groups of ``per_device`` consecutive ids, with ``per_device =
  min(DEFAULT_BLOCK, ceil(samples / global devices))``: the block one process holding all
  the global devices would run. Process p runs a contiguous range of whole groups (in
  proportion to its local devices) with that block pinned (``fixed_block``): every sample
  runs in the same compiled program, beside the same samples, as in that one process, and
  draws its keys from its global id, so its per-sample figures are bit-identical.
* The bands need the values of every sample at each band instant: at every time chunk the
  band rows of all processes are gathered into every process (an all-gather of the
  processes' arrays, `jax.experimental.multihost_utils.process_allgather`; on CPU through
  gloo collectives) and the quantiles and means are taken of the whole set in sample order,
  as in one process: bit-identical too.
* At the end the per-sample tables, traces, flagged-step records and counts of all
  processes are gathered (pickled, as byte arrays through the same all-gather) and merged in
  the order one process makes them (the per-sample table in id order, the traces and
  records chunk by chunk in sample order, the records cut at ``record_capacity``).
  Only process 0 writes the result folder; the others write nothing.

Nothing here needs a shared file system: everything travels through JAX's collectives.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pickle
from typing import Any

__all__ = [
    "Launch",
    "LaunchError",
    "launch_from_options",
    "initialize",
    "gather_objects",
    "slice_plan",
    "distributed_montecarlo",
]


class LaunchError(ValueError):
    """Options of a multi-process launch that do not fit together (the message names them)."""


@dataclasses.dataclass(frozen=True)
class Launch:
    """How this process joins a multi-process run: ``auto`` (the launcher's environment,
    read by `jax.distributed.initialize` itself), or explicit coordinator, process count and
    process id."""

    method: str  # "explicit" | "slurm" | "openmpi"
    coordinator: str | None = None
    num_processes: int | None = None
    process_id: int | None = None


def _env_int(name: str) -> int | None:
    try:
        return int(os.environ[name])
    except (KeyError, ValueError):
        return None


def detected_launcher() -> str | None:
    """``slurm`` inside a job step of several tasks (``srun``: SLURM_STEP_NUM_TASKS > 1),
    ``openmpi`` under ``mpirun`` of several ranks (OMPI_COMM_WORLD_SIZE > 1), else None.
    A batch script's own shell (one task, even in a job of several) is not detected: it
    runs the study in one process."""
    if (_env_int("SLURM_STEP_NUM_TASKS") or 0) > 1:
        return "slurm"
    if (_env_int("OMPI_COMM_WORLD_SIZE") or 0) > 1:
        return "openmpi"
    return None


def launch_from_options(
    coordinator: str | None,
    num_processes: int | None,
    process_id: int | None,
    *,
    distributed: str = "auto",
) -> Launch | None:
    """The launch of this process from the ``run`` options, checked before any work;
    None: one process (today's run).

    ``distributed``: ``auto`` (explicit options if given, else a detected launcher, else
    one process), ``on`` (explicit options, else a launcher must be detected), ``off``
    (one process; explicit options are refused)."""
    explicit = [coordinator, num_processes, process_id]
    if distributed not in ("auto", "on", "off"):
        raise LaunchError(f"--distributed: auto, on or off, got {distributed!r}")
    if any(x is not None for x in explicit):
        if distributed == "off":
            raise LaunchError(
                "--coordinator/--num-processes/--process-id: given with --distributed off"
            )
        missing = [
            name
            for name, v in zip(
                ("--coordinator", "--num-processes", "--process-id"), explicit, strict=True
            )
            if v is None
        ]
        if missing:
            raise LaunchError(
                f"{', '.join(missing)}: missing (a plain multi-process launch needs "
                "--coordinator HOST:PORT, --num-processes N and --process-id I)"
            )
        host, _, port = coordinator.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise LaunchError(f"--coordinator: HOST:PORT, got {coordinator!r}")
        if num_processes < 1:
            raise LaunchError(f"--num-processes: must be >= 1, got {num_processes}")
        if not 0 <= process_id < num_processes:
            raise LaunchError(
                f"--process-id: must be in 0 .. {num_processes - 1}, got {process_id}"
            )
        if num_processes == 1:
            return None
        return Launch("explicit", coordinator, num_processes, process_id)
    if distributed == "off":
        return None
    found = detected_launcher()
    if found is None:
        if distributed == "on":
            raise LaunchError(
                "--distributed on: no multi-process launcher found (srun with several tasks: "
                "SLURM_STEP_NUM_TASKS > 1; mpirun: OMPI_COMM_WORLD_SIZE > 1); or give "
                "--coordinator, --num-processes and --process-id"
            )
        return None
    return Launch(found)


def initialize(launch: Launch, *, timeout_s: int = 300) -> None:
    """Join the multi-process run (before JAX's backends start: call it before any JAX
    computation). CPU devices talk through gloo collectives."""
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if launch.method == "explicit":
        jax.distributed.initialize(
            launch.coordinator,
            num_processes=launch.num_processes,
            process_id=launch.process_id,
            initialization_timeout=timeout_s,
        )
    else:
        jax.distributed.initialize(initialization_timeout=timeout_s)


def _allgather(x):
    import numpy as np
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x))


def gather_objects(obj: Any) -> list[Any]:
    """Every process's ``obj`` (picklable), in process order, in every process."""
    import numpy as np

    data = np.frombuffer(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL), np.uint8)
    sizes = _allgather(np.array([data.size], np.int64))[:, 0]
    buf = np.zeros(int(sizes.max()), np.uint8)
    buf[: data.size] = data
    every = _allgather(buf)
    return [pickle.loads(every[p, : int(sizes[p])].tobytes()) for p in range(len(sizes))]


def slice_plan(n_samples: int, devices_per_process: list[int], block: int | None = None):
    """(per_device, [(first, count) per process]): groups of ``per_device`` consecutive
    sample ids, ``per_device = min(block or DEFAULT_BLOCK, ceil(n / all devices))``, shared
    among the processes in contiguous ranges of whole groups in proportion to their devices.

    Raises:
        LaunchError: fewer groups than processes (a process would have no sample)."""
    from cdpr_jax.engine.montecarlo import DEFAULT_BLOCK

    total = sum(devices_per_process)
    per_device = min(block or DEFAULT_BLOCK, math.ceil(n_samples / total))
    groups = math.ceil(n_samples / per_device)
    cuts, acc = [0], 0
    for d in devices_per_process:
        acc += d
        cuts.append(groups * acc // total)
    slices = []
    for p in range(len(devices_per_process)):
        first = cuts[p] * per_device
        stop = min(cuts[p + 1] * per_device, n_samples)
        slices.append((first, stop - first))
    if any(count <= 0 for _, count in slices):
        raise LaunchError(
            f"montecarlo.samples: {n_samples} samples make {groups} blocks of {per_device} "
            f"per device, fewer than the {len(devices_per_process)} processes (each needs "
            "one); more samples or fewer processes"
        )
    return per_device, slices


def distributed_montecarlo(study, n_samples: int, key, **kw):
    """`cdpr_jax.run_montecarlo` of the whole study, run in every process of the
    multi-process run on its slice (`slice_plan`), merged (see the module doc): every
    process returns the same `MonteCarloResult`, the figures of one process for the same
    key."""
    import jax
    import numpy as np
    import pandas as pd

    import cdpr_jax
    from cdpr_jax.engine.montecarlo import MonteCarloResult

    n_proc = jax.process_count()
    me = jax.process_index()
    counts = [0] * n_proc
    for d in jax.devices():
        counts[d.process_index] += 1
    per_device, slices = slice_plan(n_samples, counts, kw.pop("block_size", None))
    first, mine = slices[me]
    n_max = max(c for _, c in slices)
    signals = 1 + study.robot.n_cables

    def band_gather(rows):
        pad = np.full((rows.shape[0], n_max, signals), np.nan)
        pad[:, : rows.shape[1]] = rows
        every = _allgather(pad)  # (processes, rows, n_max, signals)
        return np.concatenate([every[p][:, :c] for p, (_, c) in enumerate(slices)], axis=1)

    trace_samples = tuple(kw.get("trace_samples", (0,)))
    capacity = kw.get("record_capacity", 1000)
    part = cdpr_jax.run_montecarlo(
        study,
        mine,
        key,
        block_size=per_device,
        fixed_block=True,
        first_sample=first,
        band_gather=band_gather,
        **kw,
    )
    parts = gather_objects(
        {
            "per_sample": part.per_sample,
            "traces": part.traces,
            "records": part.records,
            "flag_counts": part.flag_counts,
            "timings": part.timings,
        }
    )
    chunk = kw.get("chunk_steps", 500)
    n_total = study.settings.timing.n_inner
    chunks = [min(chunk, n_total - s) for s in range(0, n_total, chunk)]
    traces = _merge_traces(parts, slices, trace_samples, n_samples, chunks)
    records = _merge_records(parts, chunk, capacity)
    flag_counts = {
        k: sum(int(p["flag_counts"][k]) for p in parts)
        for k in parts[0]["flag_counts"]
        if k not in ("records_kept", "records_dropped")
    }
    flag_counts["records_kept"] = len(records)
    flag_counts["records_dropped"] = flag_counts["flagged_steps"] - len(records)
    tims = [p["timings"] for p in parts]
    run_s = max(t["run_s"] for t in tims)
    compile_s = max(t["compile_s"] for t in tims)
    memory: dict[str, int] = {}
    for t in tims:
        for k, v in t["chunk_memory_bytes"].items():
            memory[k] = memory.get(k, 0) + v
    timings = {
        "setup_s": max(t["setup_s"] for t in tims),
        "compile_s": compile_s,
        "run_s": run_s,
        "sample_steps_per_s": n_samples * n_total / max(run_s - compile_s, 1e-9),
        "devices": [d for t in tims for d in t["devices"]],
        "block_size": per_device,
        "chunk_memory_bytes": memory,
        "processes": n_proc,
        "process_samples": [c for _, c in slices],
        "process_run_s": [t["run_s"] for t in tims],
    }
    return MonteCarloResult(
        per_sample=pd.concat([p["per_sample"] for p in parts], ignore_index=True),
        bands=part.bands,
        optimal=part.optimal,
        traces=traces,
        records=records,
        flag_counts=flag_counts,
        timings=timings,
        n_samples=n_samples,
    )


def _merge_traces(parts, slices, trace_samples, n_samples, chunks):
    """The traces of all processes in the order of one process: chunk by chunk, in the
    order of trace_samples. Process p's table holds, for each chunk, the rows of its traced
    samples (in trace_samples order) one after the other."""
    import pandas as pd

    traced = [i for i in trace_samples if 0 <= i < n_samples]
    if not traced:
        return pd.DataFrame()
    own = [[i for i in traced if f <= i < f + c] for f, c in slices]
    owner = [next(p for p, (f, c) in enumerate(slices) if f <= i < f + c) for i in traced]
    pieces = []
    start = [0] * len(slices)  # the first row of the current chunk in each process's table
    for n_c in chunks:
        used = [0] * len(slices)
        for p in owner:
            lo = start[p] + used[p] * n_c
            pieces.append(parts[p]["traces"].iloc[lo : lo + n_c])
            used[p] += 1
        for p in range(len(slices)):
            start[p] += len(own[p]) * n_c
    return pd.concat(pieces, ignore_index=True)


def _merge_records(parts, chunk_steps, capacity):
    """The flagged-step records in the order of one process (chunk by chunk, the samples in
    id order), cut at ``capacity``: each process's records are in that order restricted to
    its samples, and it kept the first ``capacity`` of them."""
    by_chunk: dict[int, list] = {}
    for p in parts:
        for r in p["records"]:
            by_chunk.setdefault(r.step_index // chunk_steps, []).append(r)
    out = []
    for c in sorted(by_chunk):
        out.extend(by_chunk[c])
    return out[:capacity]
