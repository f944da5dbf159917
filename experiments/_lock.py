"""One writer per result folder or sweep root: a lock file beside the folder.

``folder_lock(FOLDER)`` holds ``PARENT/.NAME.cdpr-mc.lock`` for the duration of a ``with``
block: an advisory ``flock`` that the kernel releases when the holder exits, however it
exits (``kill -9`` included). The file holds the holder's process id, host, start and
command line, so a second writer is refused with the name of the process that holds the
folder. A lock file left by a dead process (its ``flock`` is gone) is stale: it is cleared,
with a message naming that process. Where ``fcntl`` is missing, the file is created
exclusively and a holder that is no longer running counts as stale.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from ._safety import LOCK_SUFFIX, FolderError, identity, pid_alive

try:
    import fcntl
except ImportError:  # not POSIX
    fcntl = None

__all__ = ["LockedError", "folder_lock", "lock_path"]


class LockedError(FolderError):
    """Another process holds the folder (the message names it)."""


def lock_path(folder: Path) -> Path:
    folder = Path(os.path.abspath(folder))
    return folder.parent / f".{folder.name}{LOCK_SUFFIX}"


def _describe(info: dict[str, Any] | None) -> str:
    if not info:
        return "another process (no details in the lock file)"
    text = f"process {info.get('pid')} on {info.get('host')}"
    if info.get("command"):
        text += f" ({info['command']}"
        text += f", since {info['since']})" if info.get("since") else ")"
    return text


def _read(fd: int) -> dict[str, Any] | None:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        data = os.read(fd, 65536)
        info = json.loads(data.decode() or "null")
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return info if isinstance(info, dict) else None


def _write(fd: int, info: dict[str, Any]) -> None:
    os.lseek(fd, 0, os.SEEK_SET)
    os.ftruncate(fd, 0)
    os.write(fd, (json.dumps(info) + "\n").encode())
    os.fsync(fd)


def _acquire_flock(path: Path, folder: Path, what: str) -> tuple[int, dict[str, Any] | None]:
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = _read(fd)
            os.close(fd)
            raise LockedError(
                f"{folder}: {what} is in use by {_describe(holder)}; wait for it to finish or "
                f"stop it (lock file {path})"
            ) from None
        # the holder we waited for may have removed the file: lock the file at the path
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if same:
            return fd, _read(fd)
        os.close(fd)


def _acquire_exclusive(path: Path, folder: Path, what: str) -> tuple[int, dict[str, Any] | None]:
    for _ in range(3):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            return fd, None
        except FileExistsError:
            try:
                holder = json.loads(path.read_text() or "null")
            except (OSError, ValueError):
                holder = None
            alive = (
                isinstance(holder, dict)
                and holder.get("host") == platform.node()
                and pid_alive(int(holder.get("pid", -1)), holder.get("process_start"))
            )
            if alive or (isinstance(holder, dict) and holder.get("host") != platform.node()):
                raise LockedError(
                    f"{folder}: {what} is in use by {_describe(holder)}; wait for it to finish "
                    f"or stop it (lock file {path})"
                ) from None
            path.unlink(missing_ok=True)
    raise LockedError(f"{folder}: could not take the lock file {path}")


@contextlib.contextmanager
def folder_lock(
    folder: Path, what: str = "the folder", echo: Callable[[str], None] | None = None
) -> Iterator[Path]:
    """Hold the lock of ``folder`` (created beside it) for the ``with`` block.

    Raises:
        LockedError: another running process holds it (the message names the process).
    """
    folder = Path(os.path.abspath(folder))
    folder.parent.mkdir(parents=True, exist_ok=True)
    path = lock_path(folder)
    acquire = _acquire_flock if fcntl is not None else _acquire_exclusive
    fd, previous = acquire(path, folder, what)
    try:
        me = identity()
        if previous and previous.get("pid") != me["pid"] and echo is not None:
            echo(f"cleared the stale lock of {_describe(previous)}: it is no longer running")
        _write(fd, me)
        yield path
    finally:
        with contextlib.suppress(OSError):
            path.unlink()
        os.close(fd)
