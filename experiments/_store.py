"""The results store: Parquet tables and JSON manifests, written atomically.

Every file is written to a temporary sibling and moved into place with ``os.replace``, so a
reader never sees half a file. `load` reads a result folder (a run, or a sweep root with its
points) back into pandas DataFrames and the manifest.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import platform
import shutil
import sys
import tempfile
import warnings
from importlib import metadata
from pathlib import Path
from typing import Any

from cdpr_jax._xla_flags import cpu_model

from . import _interrupt as interrupt
from ._safety import (
    COMPLETE_MARKER,
    TMP_OWNER,
    FolderError,
    _within,
    check_replaceable,
    clean_stale_tmp,
    exchange,
    is_complete_result,
    is_ours,
    read_complete,
    write_complete,
    write_owner,
    write_tmp_owner,
)
from ._schema import StudyConfig
from ._shipped import robot_file

__all__ = [
    "Results",
    "load",
    "json_safe",
    "resolved_dict",
    "write_json",
    "write_table",
    "write_jsonl",
    "manifest_base",
    "publish_folder",
    "update_folder",
    "COMPLETE_MARKER",
]

MANIFEST = "manifest.json"


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _work_folder(final: Path, echo) -> Path:
    """The path of this process's temporary folder beside ``final`` (not made yet), after
    the stale temporary folders of earlier runs there were cleaned away; a leftover of this
    process id is removed only if it is one of ours."""
    clean_stale_tmp(final.parent, final.name, echo=echo)
    clean_stale_tmp(final.parent, echo=echo)
    tmp = final.parent / f".tmp-{final.name}-{os.getpid()}"
    if tmp.exists():
        if not is_ours(tmp):
            raise FolderError(f"{tmp}: exists and is not a temporary folder of cdpr-mc")
        shutil.rmtree(tmp)
    return tmp


def publish_folder(
    final: Path, fill, *, replace: bool = False, kind: str | None = None, echo=None
) -> Any:
    """Run ``fill(tmp)`` in a temporary sibling ``.tmp-NAME-PID`` of ``final`` (marked as this
    tool's), write the completion marker with the inventory of its files, then put it in
    place of ``final``; on any error the temporary folder is removed and ``final`` is left as
    it was. An existing ``final`` must be empty, or (``replace``) a complete result of this
    tool holding only its own files (`check_replaceable`); it is swapped out atomically where
    the file system allows, then removed. ``kind`` defaults to the manifest's. Returns what
    ``fill`` returns."""
    final = Path(os.path.abspath(final))
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = _work_folder(final, echo)
    tmp.mkdir()
    try:
        write_owner(tmp)
        result = fill(tmp)
        if kind is None:
            has = (tmp / MANIFEST).is_file()
            kind = read_json(tmp / MANIFEST).get("kind", "unknown") if has else "unknown"
        write_complete(tmp, kind)
        interrupt.check()  # a Ctrl-C swallowed on the way: nothing is put in place
        if final.exists() and any(final.iterdir()):
            if not replace:
                raise FolderError(f"{final}: exists and is not empty")
            check_replaceable(final)
            exchange(tmp, final)
            shutil.rmtree(tmp)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return result


def update_folder(final: Path, fn, *, echo=None) -> Any:
    """Change a complete result folder as one step: ``fn(tmp)`` works on a copy (files
    hard-linked where possible; every write replaces a file, so the originals are untouched),
    then the copy takes the folder's place. If ``fn`` fails, the folder is left as it was.
    The inventory of the completion marker gains the files ``fn`` wrote and nothing else.
    A file the tool did not write (not in the inventory) that ``fn`` would replace or remove
    refuses the change (FolderError naming it; the folder left as it was), and so does one
    in the way of a folder ``fn`` makes; errors name the folder, not its copy. Returns what
    ``fn`` returns."""
    final = Path(os.path.abspath(final))
    tmp = _work_folder(final, echo)
    done = read_complete(final) or {}
    known = set(done.get("files", []))

    def link(src, dst):
        try:
            os.link(src, dst)
        except OSError:
            shutil.copy2(src, dst)

    shutil.copytree(
        final,
        tmp,
        symlinks=True,
        copy_function=link,
        ignore=lambda d, names: [n for n in names if n.startswith(".tmp-")],
    )
    try:
        write_tmp_owner(tmp)
        (tmp / COMPLETE_MARKER).unlink(missing_ok=True)
        before = _inodes(tmp)
        try:
            result = fn(tmp)
        except OSError as exc:
            raise _in_the_way(exc, tmp, final) from None
        except Exception as exc:
            raise _named(exc, tmp, final) from None
        after = _inodes(tmp)
        (tmp / TMP_OWNER).unlink(missing_ok=True)
        written = {p for p, ino in after.items() if before.get(p) != ino}
        foreign = set(before) - known - {TMP_OWNER}
        clobbered = sorted(foreign & (written | (set(before) - set(after))))
        if clobbered:
            raise FolderError(
                f"{final}: {', '.join(clobbered)}: not written by cdpr-mc, and this command "
                "would replace or remove it; move it out of the folder first (nothing was "
                "changed)"
            )
        files = (known & set(after)) | written
        files.discard(TMP_OWNER)
        write_complete(tmp, done.get("kind", "unknown"), sorted(files))
        interrupt.check()
        exchange(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(tmp, ignore_errors=True)  # the previous version
    return result


def _named(exc: Exception, tmp: Path, final: Path) -> Exception:
    """``exc`` with the working copy's path in its message replaced by the folder's (the copy
    is gone when the user reads it); ``exc`` itself where its type cannot be rebuilt so."""
    msg = str(exc)
    if str(tmp) not in msg:
        return exc
    try:
        return type(exc)(msg.replace(str(tmp), str(final)))
    except Exception:
        return exc


def _in_the_way(exc: OSError, tmp: Path, final: Path) -> Exception:
    """An OSError of ``fn`` on the working copy, said of the folder: a file where a folder is
    made, or a folder where a file is written, is a FolderError naming the entry."""
    name = exc.filename
    if isinstance(exc, FileExistsError | NotADirectoryError | IsADirectoryError) and name:
        path = Path(os.fsdecode(name))
        if _within(tmp, path):
            entry = final / path.relative_to(tmp)
            return FolderError(
                f"{entry}: in the way of what this command writes ({exc.strerror}; not written "
                "by cdpr-mc?); move it out of the folder first (nothing was changed)"
            )
    return _named(exc, tmp, final)


def _inodes(folder: Path) -> dict[str, int]:
    out = {}
    for dirpath, _, filenames in os.walk(folder):
        for f in filenames:
            p = Path(dirpath) / f
            out[p.relative_to(folder).as_posix()] = p.stat().st_ino
    return out


def _atomic_write(path: Path, write) -> None:
    """Write through a temporary sibling then ``os.replace``: a reader sees the old file or
    the new one. The file gets the usual mode (0644 under the usual umask)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def resolved_dict(config: StudyConfig) -> dict[str, Any]:
    """The config as resolved (defaults filled, robot file absolute), JSON-safe."""
    data = config.model_dump(mode="python", exclude={"source"})
    path = robot_file(config)
    if path is not None:
        data["robot"]["file"] = str(path)
    data["controller"]["duration"] = config.duration
    return json_safe(data)


def json_safe(obj: Any) -> Any:
    """Non-finite floats as the strings 'inf', '-inf', 'nan'; tuples as lists."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if hasattr(obj, "item") and not isinstance(obj, str | bytes):
        return json_safe(obj.item())
    return obj


def write_json(path: Path, data: Any) -> None:
    """Atomic JSON write (non-finite floats become strings, see `json_safe`)."""
    text = json.dumps(json_safe(data), indent=2, sort_keys=False) + "\n"
    _atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def write_jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    """Atomic JSON-lines write, one row per line."""
    text = "".join(json.dumps(json_safe(r)) + "\n" for r in rows)
    _atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def write_table(path: Path, df) -> None:
    """Atomic Parquet write of a DataFrame; columns pyarrow cannot type become JSON text."""
    import pyarrow as pa  # deferred: pyarrow is slow to import
    import pyarrow.parquet as pq

    df = df.reset_index(drop=True)
    try:
        table = pa.Table.from_pandas(df, preserve_index=False)
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError):
        df = df.copy()
        for col in df.columns:
            try:
                pa.array(df[col])
            except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError):
                df[col] = [json.dumps(_plain(v)) for v in df[col]]
        table = pa.Table.from_pandas(df, preserve_index=False)
    _atomic_write(path, lambda tmp: pq.write_table(table, tmp))


def _plain(v: Any) -> Any:
    return json_safe(v.tolist() if hasattr(v, "tolist") else v)


def read_json(path: Path) -> Any:
    return json.loads(Path(path).read_text())


def versions() -> dict[str, str]:
    """Versions of python, jax, numpy and cdpr-jax (jax only if already imported), and what
    XLA compiled for: the CPU and XLA_FLAGS (XLA compiles for the host CPU, and another
    vector instruction set changes the last bits of the results: docs/experiments.md,
    "Reproducibility")."""
    out = {"python": platform.python_version()}
    for dist in ("jax", "jaxlib", "numpy", "cdpr-jax", "python-flint"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    if "jax" in sys.modules:
        import jax  # only when a run has imported it already

        out["device"] = str(jax.devices()[0])
        out["backend"] = jax.default_backend()
    out["cpu"] = cpu_model()
    out["xla_flags"] = os.environ.get("XLA_FLAGS", "")
    return out


def manifest_base(config, *, kind: str) -> dict[str, Any]:
    """Manifest fields common to every result folder: kind, config as resolved, versions."""
    return {
        "kind": kind,
        "name": config.name,
        "source": config.source,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "host": platform.node(),
        "versions": versions(),
        "config": resolved_dict(config),
    }


@dataclasses.dataclass
class Results:
    """A loaded result folder.

    Attributes:
        path: the folder. manifest: its manifest.json (dict).
        tables: name -> pandas DataFrame, one per ``*.parquet`` file (``per_sample``,
            ``bands``, ``timeseries``, ...). metrics: metrics.json of a single run, if any.
        records: the flagged-step records (list of dicts), if any.
        points: for a sweep root, point name -> `Results` (finished points only).
        complete: the folder has the tool's completion marker (False: an unfinished sweep,
            or a folder not written or not finished by cdpr-mc; `load` warns then).
    """

    path: Path
    manifest: dict[str, Any]
    tables: dict[str, Any]
    metrics: dict[str, Any] | None = None
    records: list[dict[str, Any]] | None = None
    certification: dict[str, Any] | None = None
    points: dict[str, Results] | None = None
    complete: bool = True

    def __getitem__(self, name: str):
        return self.tables[name]

    def __contains__(self, name: str) -> bool:
        return name in self.tables

    @property
    def kind(self) -> str:
        return self.manifest.get("kind", "unknown")


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The rows of a JSON-lines file; a damaged line raises ValueError naming file and line."""
    path = Path(path)
    rows = []
    for i, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except ValueError as exc:
            raise ValueError(
                f"{path}:{i}: not valid JSON ({exc}); the file is truncated or damaged"
            ) from None
    return rows


def read_table(path: Path):
    """A Parquet file as a DataFrame; a damaged file raises ValueError naming it."""
    import pandas as pd  # deferred: pandas and pyarrow are slow to import
    import pyarrow as pa

    try:
        return pd.read_parquet(path)
    except (OSError, pa.ArrowException, ValueError) as exc:
        raise ValueError(f"{path}: cannot read this Parquet file ({exc})") from None


def load(path: str | Path, *, warn_incomplete: bool = True) -> Results:
    """Load a run folder or a sweep root (``cdpr-mc run`` / ``cdpr-mc sweep`` output).

    A folder without the completion marker (an interrupted sweep: its finished points only;
    or a folder cdpr-mc did not write or finish) is loaded with ``Results.complete`` False
    and a UserWarning (``warn_incomplete``).

    Raises:
        FileNotFoundError: no manifest.json. ValueError: a damaged file (named).
    """
    path = Path(path)
    if not (path / MANIFEST).is_file():
        raise FileNotFoundError(f"{path}: no {MANIFEST} (not a cdpr-mc result folder)")
    complete = is_complete_result(path)
    if not complete and warn_incomplete:
        warnings.warn(
            f"{path}: not a complete result of cdpr-mc (no {COMPLETE_MARKER} or owner marker: "
            "an unfinished sweep or run, or a folder it did not write); what it holds may be "
            "partial",
            UserWarning,
            stacklevel=2,
        )
    manifest = _read_json_named(path / MANIFEST)
    tables = {p.stem: read_table(p) for p in sorted(path.glob("*.parquet"))}
    metrics = _read_json_named(path / "metrics.json") if (path / "metrics.json").is_file() else None
    cert = (
        _read_json_named(path / "certification.json")
        if (path / "certification.json").is_file()
        else None
    )
    records = read_jsonl(path / "records.jsonl") if (path / "records.jsonl").is_file() else None
    points = None
    if manifest.get("kind") == "sweep":
        points = {
            e["name"]: load(path / e["name"])
            for e in manifest.get("points", [])
            if is_complete_result(path / e["name"])
        }
    return Results(path, manifest, tables, metrics, records, cert, points, complete)


def _read_json_named(path: Path) -> Any:
    try:
        return read_json(path)
    except ValueError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc}); the file is damaged") from None
