"""One XLA compile for all devices of a host: a one-device program compiled once, loaded
onto each further device.

The engine runs a one-device copy of its programs on every device (docs/performance.md,
"one-device programs"), and jit compiles such a program once per device: XLA's executables
are bound to the device they were compiled for, and JAX's persistent cache keys a CPU
program by its device. The main job's chunk program takes about 17 s to compile, so on two
host devices a first run spent 34 s compiling the same code twice (and 2 x 7 s on the init
program). Two compiles at once in threads are no faster: XLA's CPU compiler already uses
both cores.

On CPU devices, `programs_for` compiles a program for the first device (jit's own path: JAX's
cache, when it is on, serves it if it can) and loads the same executable onto every other
device with that device as its device assignment (0.3-1.3 s each). The same machine code
runs, so the results are the same to the last bit (the tests check it against jit's own
program on the second device). On other platforms it compiles per device as jit does (JAX's
persistent cache leaves the device out of a GPU program's key, and this module is tested on
CPUs only).

Only an executable that XLA has just compiled can be serialised again: one read back from
JAX's persistent cache loads onto another device but fails when it runs (XLA's CPU runtime
then misses some of its functions). So a freshly compiled program is serialised at once
and written, compressed, beside JAX's cache (the folder
`cdpr-jax-programs` inside it; a file is keyed by the program's text, the JAX version, the
XLA flags and the host CPU, and is written whole or not at all). A later process whose first
device is served by JAX's cache loads the other devices from that file. Where none of this
is possible (no such file, a file that cannot be read, another JAX version whose
serialisation differs), the device's program is compiled as jit would, and a fresh compile
then writes the file again (`compile_stats()` counts both ways). Deleting the folder is
always safe.

This uses `jax.experimental.serialize_executable` and three JAX internals (the pickle
format of that module, `get_compile_options`, and `register_cache` so that
`jax.clear_caches()` empties the programs kept here), and `jax.monitoring` events to tell a
fresh compile from a cache hit.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import os
import pickle
import platform
import time
import zlib
from pathlib import Path

import jax

from .._xla_flags import cpuinfo_lines

__all__ = ["clear", "compile_stats", "load_on", "programs_for"]

_log = logging.getLogger(__name__)

# (jitted function, device, argument tree, avals) -> jax.stages.Compiled
_PROGRAMS: dict = {}
_MAX_PROGRAMS = 256


class _Cache:
    """The programs above, as a cache that `jax.clear_caches()` empties (every
    compiled CPU program holds memory mappings of its own: a long-lived process frees them
    that way, README), registered with JAX's own cache management."""

    def cache_clear(self) -> None:
        _PROGRAMS.clear()

    def cache_info(self) -> str:
        return f"{len(_PROGRAMS)} programs"


_CACHE = _Cache()
try:  # JAX internal; without it, `clear()` does the same
    from jax._src.util import register_cache

    register_cache(_CACHE, "cdpr_jax per-device programs")
except (ImportError, TypeError):  # pragma: no cover - another JAX version
    pass


def clear() -> None:
    """Forget the programs made here (`jax.clear_caches()` does this too)."""
    _CACHE.cache_clear()


_STATS = {"compiled": 0, "loaded": 0}
STORE_FOLDER = "cdpr-jax-programs"


def compile_stats() -> dict:
    """How this process made its per-device programs so far: `compiled` (by XLA, or taken
    from JAX's persistent cache, for one device) and `loaded` (another device's executable
    loaded onto a device)."""
    return dict(_STATS)


def _key(fn, device, args):
    leaves, tree = jax.tree_util.tree_flatten(args)
    avals = tuple((x.shape, str(x.dtype), bool(getattr(x, "weak_type", False))) for x in leaves)
    return (fn, device, tree, avals)


@contextlib.contextmanager
def _watch_compile():
    """Yields a dict that says, once the block is done, whether XLA compiled a program in
    it (`compiled`) and whether JAX's persistent cache served one (`cache_hit`)."""
    seen = {"compiled": False, "cache_hit": False}

    def on_event(event, **_):
        if event == "/jax/compilation_cache/cache_hits":
            seen["cache_hit"] = True

    def on_duration(event, _seconds, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            seen["compiled"] = True

    jax.monitoring.register_event_listener(on_event)
    jax.monitoring.register_event_duration_secs_listener(on_duration)
    try:
        yield seen
    finally:
        jax.monitoring.unregister_event_listener(on_event)
        jax.monitoring.unregister_event_duration_listener(on_duration)


def _cpu_identity() -> str:
    """The host CPU's model and instruction-set flags (XLA compiles for the host CPU; a
    cache folder shared by machines must not hand one's code to another)."""
    lines = cpuinfo_lines("flags", "model name", "Features")
    return platform.processor() if lines is None else "".join(sorted(set(lines)))


def _text_key(lowered, device) -> str:
    import jaxlib

    parts = [
        lowered.as_text(),
        jax.__version__,
        jaxlib.__version__,
        device.client.platform,
        device.client.platform_version,
        device.device_kind,
        os.environ.get("XLA_FLAGS", ""),
        str(jax.config.jax_use_shardy_partitioner),
        platform.machine(),
        _cpu_identity(),
    ]
    return hashlib.sha256("\x00".join(parts).encode()).hexdigest()


def _store() -> Path | None:
    """The folder of serialised programs: beside JAX's persistent cache, when it is on."""
    folder = jax.config.jax_compilation_cache_dir
    return Path(folder) / STORE_FOLDER if folder else None


def _read_payload(key: str) -> bytes | None:
    store = _store()
    if store is None:
        return None
    try:
        return zlib.decompress((store / f"{key}.bin").read_bytes())
    except (OSError, zlib.error):
        return None


def _write_payload(key: str, payload: bytes) -> None:
    store = _store()
    if store is None:
        return
    tmp = store / f"{key}.{os.getpid()}.tmp"
    try:
        store.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(zlib.compress(payload, 1))  # 9.6 -> 1.5 MB in 0.05 s (chunk program)
        os.replace(tmp, store / f"{key}.bin")  # readers see a whole file or none
    except OSError as err:
        tmp.unlink(missing_ok=True)
        _log.info("could not keep a compiled program in %s: %s", store, err)


class _OnDevice(pickle.Unpickler):
    """Reads a serialised one-device program (the format of
    `jax.experimental.serialize_executable`) onto `device`: every device it names becomes
    `device`, and the executable is loaded with `device` as its device assignment."""

    def __init__(self, file, device):
        super().__init__(file)
        self.device = device
        self.backend = device.client

    def persistent_load(self, pid):
        from jax._src import compiler
        from jax._src.lib import xla_client as xc

        kind = pid[0]
        if kind == "exec":
            options = compiler.get_compile_options(
                num_replicas=1, num_partitions=1, device_assignment=[self.device]
            )
            return self.backend.deserialize_executable(
                pid[1], xc.DeviceList((self.device,)), options
            )
        if kind == "device":
            return self.device
        if kind == "client":
            return self.backend
        raise pickle.UnpicklingError(f"unknown persistent id {kind!r}")


def load_on(payload: bytes, lowered, device):
    """The serialised program `payload` (of `lowered`'s function, from
    `jax.experimental.serialize_executable.serialize` of a fresh compile) loaded onto
    `device` as a `jax.stages.Compiled`: its arguments and results on `device`."""
    unloaded, args_info, no_kwargs = _OnDevice(io.BytesIO(payload), device).load()
    if list(unloaded.device_list) != [device]:
        raise RuntimeError(f"program loaded onto {list(unloaded.device_list)}, not {device}")
    in_tree = jax.tree_util.tree_structure(lowered.args_info)
    args_info = in_tree.unflatten(args_info)
    return jax.stages.Compiled(
        unloaded.load(), [], args_info, lowered.out_tree, no_kwargs=no_kwargs
    )


def _serialize(compiled) -> bytes | None:
    from jax.experimental import serialize_executable

    try:
        return serialize_executable.serialize(compiled)[0]
    except Exception as err:  # noqa: BLE001 - another JAX version: compile per device
        _log.info("cannot serialise a compiled program (%s); compiling per device", err)
        return None


def programs_for(fn, args_per_device, devices):
    """(programs, seconds): the compiled program of the jitted one-device function `fn` for
    each device's arguments (`args_per_device[d]`, all on `devices[d]`, of the same shapes),
    and the wall-clock seconds spent making those not made before in this process.

    The first device missing a program compiles it (jit's lowering and compile; JAX's
    persistent cache serves it if it can); the other devices missing one load that
    executable, from this compile or from the folder of programs (module docstring), or,
    where neither has it, compile their own. Programs are kept for later calls with
    arguments of the same shapes."""
    keys = [_key(fn, d, a) for a, d in zip(args_per_device, devices, strict=True)]
    missing = [i for i, k in enumerate(keys) if k not in _PROGRAMS]
    if not missing:
        return [_PROGRAMS[k] for k in keys], 0.0
    t0 = time.perf_counter()
    if len(_PROGRAMS) + len(missing) > _MAX_PROGRAMS:
        clear()
        missing = list(range(len(keys)))
    first, rest = missing[0], missing[1:]
    if devices[first].platform != "cpu":  # JAX's cache shares them there; tested on CPU only
        for i in missing:
            _PROGRAMS[keys[i]] = _compile(fn.lower(*args_per_device[i]), keep=False)[0]
        return [_PROGRAMS[k] for k in keys], time.perf_counter() - t0
    lowered = fn.lower(*args_per_device[first])
    program, payload = _compile(lowered, keep=bool(rest))
    _PROGRAMS[keys[first]] = program
    if rest:
        text_key = _text_key(lowered, devices[first])
        if payload is not None:
            _write_payload(text_key, payload)
        else:
            payload = _read_payload(text_key)
        for i in rest:
            program = None
            if payload is not None:
                try:
                    program = load_on(payload, lowered, devices[i])
                    _STATS["loaded"] += 1
                except Exception as err:  # noqa: BLE001 - a damaged file, another JAX version
                    _log.info("could not load a program onto %s (%s)", devices[i], err)
            if program is None:
                program, fresh = _compile(fn.lower(*args_per_device[i]), keep=True)
                if fresh is not None:  # the folder had none, or a damaged one
                    payload = fresh
                    _write_payload(text_key, payload)
            _PROGRAMS[keys[i]] = program
    return [_PROGRAMS[k] for k in keys], time.perf_counter() - t0


def _compile(lowered, keep: bool):
    """(program, payload): `lowered` compiled (or served by JAX's persistent cache), and,
    if `keep`, its serialisation where XLA has just compiled it (else None: only a fresh
    executable can be serialised, module docstring)."""
    with _watch_compile() as seen:
        program = lowered.compile()
    _STATS["compiled"] += 1
    fresh = seen["compiled"] and not seen["cache_hit"]
    return program, _serialize(program) if keep and fresh else None
