"""JAX's persistent compilation cache, so that a second run of the same study in a new
process compiles (almost) nothing.

The compiled programs of the Monte-Carlo engine take tens of seconds to build on a small
CPU; JAX can keep them on disk, keyed by the program, the JAX version and the device. The
`cdpr-mc` command line turns the cache on (see docs/performance.md for the folder and how to
turn it off); the library never does by itself: a script calls `use_compilation_cache`.
Deleting the folder is always safe.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["is_off", "use_compilation_cache"]

# values of a folder variable (CDPR_JAX_CACHE_DIR, CDPR_TEST_JAX_CACHE) that turn the cache off
_OFF = ("off", "none", "0", "false", "")


def is_off(value: str | None) -> bool:
    """True when ``value``, a cache-folder environment variable's, turns the cache off
    (``off``, ``none``, ``0``, ``false`` or empty, any case); None (the variable not set) is
    not off. Imports no JAX."""
    return value is not None and value.strip().lower() in _OFF


def use_compilation_cache(path: str | Path) -> Path:
    """Keep JAX's compiled programs in the folder `path` (made if missing), for this process
    and the later ones that use the same folder. Every program is kept, however quickly it
    compiled (JAX's default keeps only those over a second: the engine's few dozen small
    programs, the schedule's and the reductions', would then be compiled again in every
    process, several seconds on a small CPU). Returns the folder."""
    import jax

    folder = Path(path).expanduser()
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return folder
