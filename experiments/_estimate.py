"""How much memory and time a Monte-Carlo study will take, before it runs.

`estimate` (in `experiments._probe`, which runs the probe) extrapolates from two sources:

- the sizes that do not depend on the engine's internals, computed from the config: the
  band rows of one time chunk gathered on the host for every sample
  (``chunk_steps / band_stride x samples x (1 + cables)`` floats, about three copies while the
  quantiles are taken), the per-sample table, the band and trace tables, the records, the
  command schedule on every device, and the certification's worker processes (each holds
  one chunk of flagged steps at a time);
- a short timed run (the probe) through the public ``cdpr_jax.run_montecarlo``: one block
  of the study's own per-device size over one time chunk. Its ``timings`` give the memory
  of one compiled chunk (``chunk_memory_bytes``: arguments, outputs, temporaries of one
  block) and the speed (``sample_steps_per_s``); the state of every block stays in memory
  for the whole run, so the device part is ``blocks x (arguments + 2 x outputs) +
  temporaries``. Without the probe a per-sample allowance measured on CPU stands in for it.

The estimate is a guide, not a bound (see ``docs/experiments.md``); a study whose estimate
exceeds the machine's memory is refused (`check_memory`) before anything is computed.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from pathlib import Path
from typing import Any

__all__ = [
    "Estimate",
    "ResourceError",
    "check_memory",
    "extrapolate",
    "gib",
    "layout",
    "machine_memory",
    "schedule_bytes",
]

# Without a probe: state, metric accumulators and sample parameters of one sample on the
# devices, bytes, as A + B x cables (the arguments of one chunk per sample, measured on
# CPU: 923 bytes for 8 cables; with a margin of 1.5). A block holds its state, the next
# state and the band rows of two chunks.
STATE_BYTES_BASE = 300
STATE_BYTES_PER_CABLE = 135
# Before a real run, the probe runs only for studies of at least this many sample-steps: it
# compiles a program of its own (10-60 s), a small price only for long studies.
PROBE_ABOVE_SAMPLE_STEPS = 5e7
# Samples per device in one block when cdpr_jax is not imported (its DEFAULT_BLOCK).
DEFAULT_BLOCK = 256
# The probe covers the whole study when it is at most this many chunks long.
WHOLE_STUDY_CHUNKS = 4
# A certification worker process: its imports, and the fast pass's arrays per record of the
# chunk it holds (peak resident memory of `certify.certify_chunk` on the main job's flagged
# steps in a new process: 45 MB imported, 107 MB with 1024 records, 288 MB with 4096).
CERT_WORKER_BYTES = 50 * 2**20
CERT_BYTES_PER_RECORD = 60 * 2**10


class ResourceError(Exception):
    """The study would not fit in this machine's memory (the message holds the estimate)."""


def gib(x: float) -> str:
    return f"{x / 2**30:.3g} GiB" if x >= 2**30 else f"{x / 2**20:.3g} MiB"


def _duration(s: float) -> str:
    if s < 90:
        return f"{s:.3g} s"
    if s < 5400:
        return f"{s / 60:.3g} min"
    return f"{s / 3600:.3g} h"


def machine_memory() -> tuple[int, int]:
    """(total, available) bytes of memory for this process: physical memory, or the
    cgroup's limit when lower; available from /proc/meminfo (total where unknown)."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for p in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(p).read_text().strip()
        except OSError:
            continue
        if text.isdigit():
            total = min(total, int(text))
    available = total
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                available = min(total, int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    return int(total), int(available)


def _rss() -> int:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0


@dataclasses.dataclass
class Estimate:
    """Memory (bytes) and time (s) of a Monte-Carlo study, and what they came from."""

    samples: int
    steps: int
    cables: int
    devices: int
    block: int
    blocks: int
    memory: dict[str, int]
    machine_bytes: int
    available_bytes: int
    seconds: dict[str, float] | None = None
    probe: dict[str, Any] | None = None

    @property
    def total_bytes(self) -> int:
        return int(sum(self.memory.values()))

    @property
    def total_seconds(self) -> float | None:
        return None if self.seconds is None else float(sum(self.seconds.values()))

    def lines(self) -> list[str]:
        """The estimate in words, one item a line."""
        out = [
            f"study: {self.samples} samples x {self.steps} inner steps "
            f"({self.samples * self.steps:.3g} sample-steps), {self.cables} cables, on "
            f"{self.devices} device(s) in {self.blocks} block(s) of {self.block} per device",
            f"memory: about {gib(self.total_bytes)} at the peak ("
            + ", ".join(f"{k.replace('_', ' ')} {gib(v)}" for k, v in self.memory.items() if v)
            + f"); this machine: {gib(self.machine_bytes)}, {gib(self.available_bytes)} free",
        ]
        if self.seconds is not None:
            parts = ", ".join(f"{k} {_duration(v)}" for k, v in self.seconds.items())
            out.append(
                f"time: about {_duration(self.total_seconds)} ({parts}; at "
                f"{self.probe['sample_steps_per_s']:.3g} sample-steps/s measured on "
                f"{self.probe['samples']} samples x {self.probe['steps']} steps); the run "
                "without uncertainty and the certification come on top"
            )
        else:
            out.append("time: not estimated (no probe run)")
        return out

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["total_bytes"] = self.total_bytes
        d["total_seconds"] = self.total_seconds
        return d


def _default_block() -> int:
    """The engine's samples per device in one block (read only when the engine is already
    imported: `validate --no-workspace` does not import JAX)."""
    montecarlo = sys.modules.get("cdpr_jax.engine.montecarlo")
    return int(getattr(montecarlo, "DEFAULT_BLOCK", DEFAULT_BLOCK))


def layout(config, n_devices: int) -> dict[str, int]:
    mc = config.montecarlo
    block_default = _default_block()
    per_device = min(block_default, math.ceil(mc.samples / n_devices))
    blocks = math.ceil(mc.samples / (per_device * n_devices))
    dt1, dt2 = config.controller.dt1, config.controller.dt2
    steps = round(config.duration / dt1) * round(dt1 / dt2)
    return {"block": per_device, "blocks": blocks, "steps": steps, "ratio": round(dt1 / dt2)}


def schedule_bytes(steps: int, ratio: int, m: int, n_devices: int) -> int:
    # desired positions and rotations and optimal tensions at every inner instant, commands
    # and target times at every high-level period; one copy per device
    return 8 * n_devices * ((steps + 1) * (12 + m) + (steps // max(ratio, 1)) * (m + 1))


def _host_bytes(config, m: int, steps: int) -> dict[str, int]:
    mc = config.montecarlo
    n = mc.samples
    rows = min(mc.chunk_steps, steps) // mc.band_stride
    traced = len([i for i in mc.trace_samples if i < n])
    return {
        "band_rows_of_a_chunk": 3 * rows * n * (1 + m) * 8,
        "sample_parameters": 2 * n * (m + 12) * 8,
        "per_sample_table": 2 * n * (20 + 4 * m) * 8,
        "band_table": (steps // mc.band_stride) * (1 + m) * 120,
        "traces": 2 * steps * traced * (2 + m) * 8,
        "records": 3 * mc.record_capacity * (40 + 12 * m) * 8,
    }


def _certification_bytes(config) -> int:
    """The certification's worker processes at their peak (0: no certification)."""
    from certify._batch import cpu_count  # the cap the workers are started with

    cc = config.certification
    if not cc.enabled:
        return 0
    jobs = max(1, min(cc.n_jobs, cpu_count()))
    return jobs * (CERT_WORKER_BYTES + cc.chunk_size * CERT_BYTES_PER_RECORD)


def extrapolate(config, cables: int, n_devices: int, probe: dict[str, Any] | None) -> Estimate:
    """The estimate of a study from its config and, when given, a probe's figures
    (`run_probe`)."""
    lay = layout(config, n_devices)
    m, steps, samples = cables, lay["steps"], config.montecarlo.samples
    memory = {"this_process_now": _rss()}
    schedule = schedule_bytes(steps, lay["ratio"], m, n_devices)
    if probe is not None:
        cm = probe["chunk_memory_bytes"]
        args = max(cm.get("arguments", 0) - probe["schedule_bytes"], 0)
        per_block = args + 2 * cm.get("outputs", 0)
        memory["device_state"] = lay["blocks"] * per_block + schedule
        memory["device_chunk_temporaries"] = cm.get("temporaries", 0)
    else:
        mc = config.montecarlo
        rows = min(mc.chunk_steps, steps) // mc.band_stride
        state = STATE_BYTES_BASE + STATE_BYTES_PER_CABLE * m
        memory["device_state"] = samples * (3 * state + 2 * rows * (1 + m) * 8) + schedule
    memory.update(_host_bytes(config, m, steps))
    memory["certification_workers"] = _certification_bytes(config)
    total, available = machine_memory()
    seconds = None
    if probe is not None:
        rate = max(float(probe["sample_steps_per_s"]), 1e-9)
        # the probe's setup is mostly the compilation of the start-state program: once
        seconds = {
            "compile and setup": float(probe["compile_s"]) + float(probe["setup_s"]),
            "run": samples * steps / rate,
        }
    return Estimate(
        samples=samples,
        steps=steps,
        cables=m,
        devices=n_devices,
        block=lay["block"],
        blocks=lay["blocks"],
        memory={k: int(v) for k, v in memory.items()},
        machine_bytes=total,
        available_bytes=available,
        seconds=seconds,
        probe=probe,
    )


def check_memory(est: Estimate) -> None:
    """Raise ResourceError when the estimate exceeds the machine's memory."""
    if est.total_bytes > est.machine_bytes:
        raise ResourceError(
            f"refused: the study needs about {gib(est.total_bytes)} of memory, more than this "
            f"machine's {gib(est.machine_bytes)}; fewer samples, a smaller chunk_steps or a "
            "larger band_stride need less (the band rows of a chunk are gathered for every "
            "sample)\n  " + "\n  ".join(est.lines())
        )
