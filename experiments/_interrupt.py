"""Ctrl-C that is never lost.

Python turns SIGINT into a KeyboardInterrupt wherever the main thread happens to be. Raised
inside a callback that the runtime calls on its own (JAX's garbage-collection hook, a
finaliser), that exception is printed as "Exception ignored in ..." and dropped, and the
command would go on to the end and exit 0. So the CLI installs a handler that also records
the request (`install`), and the places where work is committed check it (`check`): before a
result folder is put in place (`experiments._store.publish_folder`, `update_folder`) and
between the points of a sweep. A request seen there raises KeyboardInterrupt again, which the
CLI reports as usual (exit 130).
"""

from __future__ import annotations

import signal
import threading

__all__ = ["install", "requested", "check"]

_requested = False


def _handler(signum, frame) -> None:
    global _requested
    _requested = True
    raise KeyboardInterrupt


def install() -> None:
    """Handle SIGINT as Python does, and remember it (from the main thread only; a fresh
    start: an earlier request is forgotten)."""
    global _requested
    _requested = False
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _handler)


def requested() -> bool:
    """Whether Ctrl-C was pressed since `install`."""
    return _requested


def check() -> None:
    """Raise KeyboardInterrupt if Ctrl-C was pressed (even if its first exception was
    swallowed where it landed)."""
    if _requested:
        raise KeyboardInterrupt
