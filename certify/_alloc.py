"""Allocator settings for the fast pass (glibc only; a no-op elsewhere).

The fast pass works on arrays of a few hundred kB to a few MB (a chunk of records times the
unknowns). glibc's malloc serves blocks above its mmap threshold (128 kB at first, raised
dynamically) with fresh `mmap` pages and gives them back on `free`, so every temporary array
of that size costs page faults (docs/certify.md, "Speed of the fast pass", has the
measurements). The fast pass therefore raises glibc's mmap threshold and its trim threshold
once per process (`mallopt`), so that such blocks are reused from the heap. It does not change
any result, only where memory comes from; the process keeps up to `trim_threshold` bytes of
freed heap.

Option: `fast_pass(..., tune_allocator=True)`; the environment variable
`CERTIFY_TUNE_ALLOCATOR=0` turns it off for every call.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 * 2**20  # bytes: blocks below come from the heap
TRIM_THRESHOLD = 256 * 2**20  # bytes of free heap kept before it is returned to the system

_done = False


def tune_allocator() -> bool:
    """Raise glibc's mmap and trim thresholds (once per process). True if they were set."""
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux") or os.environ.get("CERTIFY_TUNE_ALLOCATOR") == "0":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    ok = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
    ok &= mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
    _done = ok
    return ok
