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

__all__ = ["use_compilation_cache"]


def use_compilation_cache(path: str | Path) -> Path:
    """Keep JAX's compiled programs in the folder `path` (made if missing), for this process
    and the later ones that use the same folder. Programs that compile in under a second are
    not kept (JAX's default threshold). Returns the folder."""
    import jax

    folder = Path(path).expanduser()
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    return folder
