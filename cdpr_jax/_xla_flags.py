"""XLA settings that make the simulator fast on CPU, applied before JAX is imported.

docs/performance.md ("What was done, with its measured effect") has the measurements.

- YNNPACK fusions (on by default in jaxlib 0.10 on CPU) slow this kernel down;
  `--xla_cpu_experimental_ynn_fusion_type=` turns them off. `import cdpr_jax` itself adds
  it to XLA_FLAGS (it imports no JAX) unless the variable already names that flag.
- Splitting the CPU into one XLA host device per core and sharding the samples over them
  makes it faster again (XLA's own intra-op threading gives much less). This changes
  `jax.devices()` for the whole process, so the library does not do it on import; the
  `cdpr-mc` command line does (`use_host_devices()`), and so can a user script, before it
  imports JAX.

Both only take effect if set **before JAX's first computation**: XLA reads XLA_FLAGS once,
when JAX starts its backends (jax 0.10.2, measured: a flag set after `import jax` but before
any computation takes effect, the device count and the YNNPACK fusions alike; one set after
a computation does not). A script that has computed with JAX first keeps YNNPACK fusions
on: it runs slower, and its results can differ from those of `cdpr-mc` in the last digits
(about 1e-13 relative in event times), because the programs XLA makes differ. Both
functions warn in that case.
"""

from __future__ import annotations

import os
import platform
import sys
import warnings

__all__ = [
    "cpu_model",
    "cpuinfo_lines",
    "disable_ynn_fusions",
    "use_host_devices",
    "xla_flags_were_read",
]

_YNN = "--xla_cpu_experimental_ynn_fusion_type"
_DEVICES = "--xla_force_host_platform_device_count"


def xla_flags_were_read() -> bool:
    """True once JAX has started its backends in this process (its first computation, or
    `jax.devices()`): XLA has read XLA_FLAGS then, and a flag set later has no effect. A
    JAX that cannot say counts as started."""
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # another JAX: assume the worst
        return True


def _add_flag(name: str, value: str, what: str) -> bool:
    flags = os.environ.get("XLA_FLAGS", "")
    if name in flags:
        return False
    if xla_flags_were_read():
        warnings.warn(
            f"cdpr_jax: JAX had already computed before {what} was set, so XLA has read "
            f"XLA_FLAGS and {name}={value} has no effect in this process (the simulator runs "
            "slower, and its results can differ from those of `cdpr-mc` in the last digits). "
            "Import cdpr_jax before JAX computes anything, or start Python with "
            f"XLA_FLAGS='{name}={value}'.",
            RuntimeWarning,
            stacklevel=3,
        )
    # set even then: processes started from this one (workers) inherit it
    os.environ["XLA_FLAGS"] = f"{flags} {name}={value}".strip()
    return True


def disable_ynn_fusions() -> bool:
    """Turn YNNPACK fusions off (unless XLA_FLAGS already sets them); True if changed.
    Call it before JAX's first computation (it warns otherwise)."""
    return _add_flag(_YNN, "", "the flag that turns YNNPACK fusions off")


def use_host_devices(n: int | None = None) -> bool:
    """Expose n XLA host devices (default: the number of CPU cores available to us).
    Call it before JAX's first computation (it warns otherwise)."""
    if n is None:
        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return _add_flag(_DEVICES, str(max(1, int(n or 1))), "the number of host devices")


def cpuinfo_lines(*prefixes: str) -> list[str] | None:
    """The lines of /proc/cpuinfo that start with one of `prefixes` (in order; one per
    logical CPU), or None where there is no such file (not Linux)."""
    try:
        with open("/proc/cpuinfo") as fh:
            return [ln for ln in fh if ln.startswith(prefixes)]
    except OSError:
        return None


def cpu_model() -> str:
    """The machine and the CPU's model name (Linux: /proc/cpuinfo), e.g. 'x86_64 AMD EPYC':
    XLA compiles for the host CPU, so speed figures and the last bits of results depend on
    it (docs/experiments.md, "Reproducibility")."""
    lines = cpuinfo_lines("model name")
    model = lines[0].partition(":")[2].strip() if lines else platform.processor()
    return f"{platform.machine()} {model}".strip()
