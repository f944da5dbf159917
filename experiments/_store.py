"""The results store: Parquet tables and JSON manifests, written atomically.

Every file is written to a temporary sibling and moved into place with ``os.replace``, so a
reader never sees half a file. `load` reads a result folder (a run, or a sweep root with its
points) back into pandas DataFrames and the manifest.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = ["Results", "load", "write_json", "write_table", "write_jsonl", "manifest_base"]

MANIFEST = "manifest.json"
# written last into a finished results folder
COMPLETE_MARKER = "_COMPLETE"


def publish_folder(final: Path, fill) -> Any:
    """Run ``fill(tmp)`` in a temporary sibling ``.tmp-NAME-PID`` of ``final``, write the
    completion marker, then replace ``final`` by it; on any error the temporary folder is
    removed and ``final`` is left as it was. Returns what ``fill`` returns."""
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".tmp-{final.name}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        result = fill(tmp)
        (tmp / COMPLETE_MARKER).write_text(f"{time.time()}\n")
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return result


def _atomic_write(path: Path, write) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: Path, data: Any) -> None:
    """Atomic JSON write (non-finite floats become strings, see `json_safe`)."""
    from ._config import json_safe

    text = json.dumps(json_safe(data), indent=2, sort_keys=False) + "\n"
    _atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def write_jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    """Atomic JSON-lines write, one row per line."""
    from ._config import json_safe

    text = "".join(json.dumps(json_safe(r)) + "\n" for r in rows)
    _atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def write_table(path: Path, df) -> None:
    """Atomic Parquet write of a DataFrame; columns pyarrow cannot type become JSON text."""
    import pyarrow as pa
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
    from ._config import json_safe

    return json_safe(v.tolist() if hasattr(v, "tolist") else v)


def read_json(path: Path) -> Any:
    return json.loads(Path(path).read_text())


def versions() -> dict[str, str]:
    """Versions of python, jax, numpy and cdpr-jax (jax only if already imported)."""
    import sys
    from importlib import metadata

    out = {"python": platform.python_version()}
    for dist in ("jax", "jaxlib", "numpy", "cdpr-jax", "python-flint"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    if "jax" in sys.modules:
        import jax

        out["device"] = str(jax.devices()[0])
        out["backend"] = jax.default_backend()
    return out


def manifest_base(config, *, kind: str) -> dict[str, Any]:
    """Manifest fields common to every result folder: kind, config as resolved, versions."""
    import datetime

    from ._config import resolved_dict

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
    """

    path: Path
    manifest: dict[str, Any]
    tables: dict[str, Any]
    metrics: dict[str, Any] | None = None
    records: list[dict[str, Any]] | None = None
    certification: dict[str, Any] | None = None
    points: dict[str, Results] | None = None

    def __getitem__(self, name: str):
        return self.tables[name]

    def __contains__(self, name: str) -> bool:
        return name in self.tables

    @property
    def kind(self) -> str:
        return self.manifest.get("kind", "unknown")


def load(path: str | Path) -> Results:
    """Load a run folder or a sweep root (``cdpr-mc run`` / ``cdpr-mc sweep`` output)."""
    import pandas as pd

    from ._sweep import is_complete

    path = Path(path)
    if not (path / MANIFEST).is_file():
        raise FileNotFoundError(f"{path}: no {MANIFEST} (not a cdpr-mc result folder)")
    manifest = read_json(path / MANIFEST)
    tables = {p.stem: pd.read_parquet(p) for p in sorted(path.glob("*.parquet"))}
    metrics = read_json(path / "metrics.json") if (path / "metrics.json").is_file() else None
    cert = (
        read_json(path / "certification.json") if (path / "certification.json").is_file() else None
    )
    records = None
    if (path / "records.jsonl").is_file():
        text = (path / "records.jsonl").read_text()
        records = [json.loads(line) for line in text.splitlines() if line.strip()]
    points = None
    if manifest.get("kind") == "sweep":
        points = {
            e["name"]: load(path / e["name"])
            for e in manifest.get("points", [])
            if is_complete(path / e["name"])
        }
    return Results(path, manifest, tables, metrics, records, cert, points)
