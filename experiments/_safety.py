"""Which folders this tool may write, replace or delete, and how it does so safely.

Every folder the tool creates gets the owner marker ``.cdpr-mc`` first (JSON: tool, result
format, process id, host, creation time), and a finished result gets ``_COMPLETE`` last
(JSON: tool, format, kind, and the inventory of the files the tool wrote). The tool deletes
or replaces only folders that carry its owner marker; ``--force`` replaces only a complete
result whose files are all in its inventory, and never ``.``, an ancestor of the working
folder or a symbolic link. Temporary folders ``.tmp-NAME-PID`` of processes that are no
longer running (killed runs) are removed; those of running processes, and anything without
the owner marker, are left alone.
"""

from __future__ import annotations

import ctypes
import datetime
import json
import os
import platform
import shutil
import sys
from pathlib import Path
from typing import Any

__all__ = [
    "FolderError",
    "OWNER_MARKER",
    "COMPLETE_MARKER",
    "RESULT_FORMAT",
    "write_owner",
    "read_owner",
    "is_ours",
    "read_complete",
    "is_complete_result",
    "write_complete",
    "foreign_entries",
    "check_output_path",
    "check_replaceable",
    "clean_stale_tmp",
    "pid_alive",
    "exchange",
]

TOOL = "cdpr-mc"
# The layout of result folders; a sweep point computed under another format is recomputed.
RESULT_FORMAT = 2
OWNER_MARKER = ".cdpr-mc"
COMPLETE_MARKER = "_COMPLETE"
LOCK_SUFFIX = ".cdpr-mc.lock"
TMP_PREFIX = ".tmp-"


class FolderError(Exception):
    """A folder the tool refuses to write, replace or read (the message says why)."""


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def process_start(pid: int) -> str | None:
    """The start time of a process (Linux: field 22 of /proc/PID/stat), to tell a live
    process from a later one that reuses its id; None where unknown."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text.rsplit(")", 1)[-1].split()[19]


def pid_alive(pid: int, start: str | None = None) -> bool:
    """Whether process ``pid`` of this host is running (and, when ``start`` is given, is the
    process that started then)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    except OSError:
        return False
    if start is not None:
        now = process_start(pid)
        if now is not None and now != start:
            return False
    return True


def identity() -> dict[str, Any]:
    """This process: pid, host, start time, command line."""
    pid = os.getpid()
    return {
        "pid": pid,
        "host": platform.node(),
        "process_start": process_start(pid),
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv else "",
        "since": _now(),
    }


def _write_text(path: Path, text: str) -> None:
    from ._store import _atomic_write

    _atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def write_owner(folder: Path, kind: str | None = None) -> None:
    """Mark ``folder`` as created by this tool (written first, before anything else)."""
    data = {"tool": TOOL, "format": RESULT_FORMAT, **identity(), "kind": kind}
    _write_text(Path(folder) / OWNER_MARKER, json.dumps(data, indent=2) + "\n")


def _read_marker(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("tool") == TOOL else None


def read_owner(folder: Path) -> dict[str, Any] | None:
    """The owner marker of ``folder`` (None: not a folder this tool created)."""
    return _read_marker(Path(folder) / OWNER_MARKER)


def is_ours(folder: Path) -> bool:
    return Path(folder).is_dir() and read_owner(folder) is not None


def read_complete(folder: Path) -> dict[str, Any] | None:
    """The completion marker of ``folder`` (None: absent, or not this tool's)."""
    return _read_marker(Path(folder) / COMPLETE_MARKER)


def is_complete_result(folder: Path) -> bool:
    """A finished result of this tool: owner marker, completion marker, manifest."""
    folder = Path(folder)
    return (
        is_ours(folder)
        and read_complete(folder) is not None
        and (folder / "manifest.json").is_file()
    )


def _files(folder: Path) -> list[str]:
    """Every regular file under ``folder`` (relative POSIX paths, sorted), leaving out the
    completion marker, lock files and temporary folders."""
    out = []
    for dirpath, dirnames, filenames in os.walk(folder):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith(TMP_PREFIX))
        rel = Path(dirpath).relative_to(folder)
        for f in filenames:
            if rel == Path(".") and (f == COMPLETE_MARKER or f.endswith(LOCK_SUFFIX)):
                continue
            out.append((rel / f).as_posix())
    return sorted(out)


def write_complete(folder: Path, kind: str, files: list[str] | None = None) -> None:
    """Write the completion marker last: the kind and the inventory of the tool's files."""
    folder = Path(folder)
    data = {
        "tool": TOOL,
        "format": RESULT_FORMAT,
        "kind": kind,
        "completed": _now(),
        "files": sorted(_files(folder) if files is None else files),
    }
    _write_text(folder / COMPLETE_MARKER, json.dumps(data, indent=2) + "\n")


def foreign_entries(folder: Path) -> list[str]:
    """Entries of a complete result that the tool did not write (files not in its inventory,
    folders that hold none of its files); empty for an untouched result."""
    folder = Path(folder)
    done = read_complete(folder) or {}
    known = set(done.get("files", []))
    known_dirs = {p for f in known for p in Path(f).parents if p != Path(".")}
    out = []
    for dirpath, dirnames, filenames in os.walk(folder):
        rel = Path(dirpath).relative_to(folder)
        for d in list(dirnames):
            if rel / d not in known_dirs:
                out.append((rel / d).as_posix() + "/")
                dirnames.remove(d)
        for f in filenames:
            p = (rel / f).as_posix()
            if rel == Path(".") and (f == COMPLETE_MARKER or f.endswith(LOCK_SUFFIX)):
                continue
            if p not in known:
                out.append(p)
    return sorted(out)


def _within(a: Path, b: Path) -> bool:
    """a is b or an ancestor of b."""
    return a == b or a in b.parents


def absolute(path: Path) -> Path:
    """The absolute, normalised path (``..`` removed lexically, links kept)."""
    return Path(os.path.abspath(Path(path).expanduser()))


def check_output_path(out: Path, what: str = "--out") -> Path:
    """Refuse an output folder that can never be (re)placed: ``.``, an ancestor of the
    working folder, the root, a symbolic link, an existing file. Returns its absolute path."""
    out_abs = absolute(out)
    cwd = absolute(Path.cwd())
    if out_abs.parent == out_abs:
        raise FolderError(f"{out}: {what} cannot be the root of the file system")
    if _within(out_abs, cwd):
        raise FolderError(
            f"{out}: {what} is the working folder or one of its parents; give a new folder "
            "for the results (e.g. results/NAME)"
        )
    if out_abs.is_symlink():
        raise FolderError(f"{out}: {what} is a symbolic link; give the folder it points to")
    if out_abs.exists() and not out_abs.is_dir():
        raise FolderError(f"{out}: {what} exists and is not a folder")
    return out_abs


def _entries(folder: Path) -> list[str]:
    return sorted(p.name + ("/" if p.is_dir() else "") for p in Path(folder).iterdir())


def _listing(names: list[str], n: int = 6) -> str:
    more = f" and {len(names) - n} more" if len(names) > n else ""
    return ", ".join(names[:n]) + more


def check_replaceable(folder: Path, *, kinds: tuple[str, ...] = ("run", "montecarlo")) -> None:
    """Raise FolderError unless ``folder`` is a complete result of this tool of one of
    ``kinds`` holding only the files the tool wrote (what ``--force`` may replace)."""
    folder = Path(folder)
    if not is_ours(folder):
        names = _entries(folder)
        raise FolderError(
            f"{folder}: not a result folder of cdpr-mc (it holds {_listing(names)}); "
            "it is left as it is: choose another --out, or move its contents away"
        )
    done = read_complete(folder)
    if done is None:
        raise FolderError(
            f"{folder}: an unfinished cdpr-mc folder (no {COMPLETE_MARKER}); it is left as it "
            "is: choose another --out, or delete it yourself"
        )
    kind = done.get("kind")
    if kind not in kinds:
        raise FolderError(
            f"{folder}: holds a cdpr-mc {kind} result, which this command does not replace; "
            "choose another --out"
        )
    extra = foreign_entries(folder)
    if extra:
        raise FolderError(
            f"{folder}: holds files cdpr-mc did not write ({_listing(extra)}); it is left as "
            "it is: move them away, or choose another --out"
        )


def clean_stale_tmp(parent: Path, name: str | None = None, echo=None) -> list[Path]:
    """Remove the temporary folders (``.tmp-NAME-PID...``) under ``parent`` that this tool
    created in a process of this host that is no longer running. Only folders with the owner
    marker are candidates; ``name`` restricts the search to the temporaries of one target,
    whose lock the caller holds: then a previous version left aside by an interrupted
    replacement (``.tmp-NAME-PID.old``, see `exchange`) goes back into place if the target
    is missing (without ``name`` such folders are never touched). Returns the folders
    removed."""
    parent = Path(parent)
    if not parent.is_dir():
        return []
    removed = []
    pattern = f"{TMP_PREFIX}{name}-*" if name is not None else f"{TMP_PREFIX}*"
    host = platform.node()
    for p in sorted(parent.glob(pattern)):
        if not p.is_dir() or p.is_symlink():
            continue
        if p.name.endswith(".old"):
            if name is not None and not (parent / name).exists() and read_owner(p) is not None:
                os.rename(p, parent / name)
                if echo is not None:
                    echo(f"restored {parent / name} from {p.name} (an interrupted replacement)")
            continue
        who = _read_marker(p / TMP_OWNER) or read_owner(p)
        if who is None or who.get("host") != host:
            continue
        if pid_alive(int(who.get("pid", -1)), who.get("process_start")):
            continue
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
        if echo is not None:
            echo(f"removed {p}: temporary folder of process {who.get('pid')}, no longer running")
    return removed


# A temporary copy made to update a finished folder carries the updater's identity here (its
# owner marker is the finished folder's, which records who created the result).
TMP_OWNER = ".cdpr-mc-tmp"


def write_tmp_owner(folder: Path) -> None:
    data = {"tool": TOOL, "format": RESULT_FORMAT, **identity()}
    _write_text(Path(folder) / TMP_OWNER, json.dumps(data, indent=2) + "\n")


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _renameat2_exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux renameat2 RENAME_EXCHANGE); False if unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    rc = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (22, 38, 95):  # EINVAL, ENOSYS, EOPNOTSUPP: not on this file system
        return False
    raise OSError(err, os.strerror(err), str(a))


def exchange(new: Path, final: Path) -> None:
    """Put folder ``new`` in the place of the existing folder ``final``; the old folder is
    left at ``new``'s path (the caller removes it). Atomic where the file system supports it
    (readers see the old folder or the new one, never neither)."""
    if _renameat2_exchange(new, final):
        return
    old = new.with_name(new.name + ".old")
    os.rename(final, old)
    try:
        os.rename(new, final)
    except BaseException:
        os.rename(old, final)
        raise
    os.rename(old, new)
