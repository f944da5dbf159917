"""XLA settings that make the simulator fast on CPU, applied before JAX starts its backend.

docs/performance.md ("What was done, with its measured effect") has the measurements.

- YNNPACK fusions (on by default in jaxlib 0.10 on CPU) slow this kernel down;
  `--xla_cpu_experimental_ynn_fusion_type=` turns them off. `import cdpr_jax` adds it to
  XLA_FLAGS unless the variable already names that flag.
- Splitting the CPU into one XLA host device per core and sharding the samples over them
  makes it faster again (XLA's own intra-op threading gives much less). This changes
  `jax.devices()` for the whole process, so the library does not do it on import; the
  `cdpr-mc` command line does (`use_host_devices()`), and so can a user script, before it
  computes anything with JAX.

Both only take effect if set before JAX initialises its CPU backend (the first computation).
"""

from __future__ import annotations

import os

__all__ = ["disable_ynn_fusions", "use_host_devices"]

_YNN = "--xla_cpu_experimental_ynn_fusion_type"
_DEVICES = "--xla_force_host_platform_device_count"


def _add_flag(name: str, value: str) -> bool:
    flags = os.environ.get("XLA_FLAGS", "")
    if name in flags:
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {name}={value}".strip()
    return True


def disable_ynn_fusions() -> bool:
    """Turn YNNPACK fusions off (unless XLA_FLAGS already sets them); True if changed."""
    return _add_flag(_YNN, "")


def use_host_devices(n: int | None = None) -> bool:
    """Expose n XLA host devices (default: the number of CPU cores available to us)."""
    if n is None:
        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return _add_flag(_DEVICES, str(max(1, int(n or 1))))
