"""Sweeps: a ``sweep:`` block expands one study into points, one result folder per point.

``grid`` takes the cartesian product of its lists; ``zip`` takes its lists together (equal
lengths); with both, the zip group is one more axis of the grid (the grid varies slowest, in
the order written). Keys are dotted field paths of the study (``controller.dt2``,
``uncertainty.stiffness.fraction``, ``robot.stiffness``).

Point names are stable: ``p{index:03d}_{label}={value}_...`` with the label the last path
component (the full path when two swept paths end alike) and the value with its sign and
every digit (the shortest text that reads back to the same float), e.g.
``p000_fraction=0.02_dt2=0.001``, ``p001_low=-0.02``.

Every point is keyed by a hash of its fully resolved config (defaults filled, the robot
file's contents rather than its path) and of the result format (`point_key`). On disk
(`run_sweep`): ``ROOT/manifest.json`` and one folder per point. A point is computed in a
temporary folder ``ROOT/.tmp-NAME-PID``, its completion marker ``_COMPLETE`` is written
last, and the folder is moved into place: an interrupted run leaves no half-written point.
A rerun skips the finished points whose key is unchanged; a finished point whose config
changed (the base config, the robot file, the result format) is refused with the changed
fields named, or recomputed with ``recompute=True``. Points run in order in one process, so
points that differ only in traced values (gains, spreads, error ranges, stiffness) reuse
one compiled program; or, with a Dask client (``--cluster``, `experiments._cluster`), as
futures on its workers, each worker computing and publishing its points by the same
protocol (its temporary folder ``.tmp-NAME-PID`` carries the worker's process id: the
folder of a worker that died is removed when the point runs again). The sweep root stays
locked by the process that runs the sweep.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from . import _interrupt as interrupt
from ._config import load_yaml, validate_data
from ._lock import folder_lock
from ._points import apply_overrides, expand_sweep
from ._safety import (
    COMPLETE_MARKER,
    OWNER_MARKER,
    RESULT_FORMAT,
    FolderError,
    check_output_path,
    check_replaceable,
    clean_stale_tmp,
    is_complete_result,
    read_complete,
    read_owner,
    write_complete,
    write_owner,
)
from ._schema import StudyConfig
from ._shipped import robot_file
from ._store import json_safe, manifest_base, publish_folder, resolved_dict, write_json

__all__ = [
    "StaleSweepError",
    "run_sweep",
    "point_key",
    "COMPLETE_MARKER",
]


class StaleSweepError(FolderError):
    """Finished points of a sweep root were computed with another config (named fields)."""


# ------------------------------------------------------------------ running


def _previous_summaries(path: Path) -> dict[str, dict[str, Any]]:
    try:
        points = json.loads(path.read_text()).get("points", [])
    except (OSError, ValueError):
        return {}
    return {
        e["name"]: {k: e[k] for k in ("seconds", "summary") if k in e}
        for e in points
        if isinstance(e, dict) and "name" in e
    }


def keyed_config(config: StudyConfig) -> dict[str, Any]:
    """What a point's results depend on: the resolved config without its name, description
    and clusters, the robot as its contents (the file's fields with the inline overrides)
    instead of a path."""
    data = resolved_dict(config)
    for k in ("name", "description", "clusters"):
        data.pop(k, None)
    robot = {}
    path = robot_file(config)
    if path is not None:
        raw = load_yaml(path.read_text())
        robot = {k: v for k, v in (raw or {}).items() if k not in ("name", "source", "notes")}
    robot.update({k: v for k, v in data["robot"].items() if k != "file" and v is not None})
    robot.pop("name", None)
    data["robot"] = json_safe(robot)
    return data


def point_key(config: StudyConfig) -> str:
    """Hash of a point's resolved config (`keyed_config`) and of the result format."""
    text = json.dumps(
        {"format": RESULT_FORMAT, "config": keyed_config(config)}, sort_keys=True, default=str
    )
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out = {}
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}


def changed_fields(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """``path: old -> new`` for every field that differs between two keyed configs."""
    a, b = _flat(old), _flat(new)
    out = []
    for k in sorted(set(a) | set(b)):
        if a.get(k, "(absent)") != b.get(k, "(absent)"):
            out.append(f"{k}: {a.get(k, '(absent)')!r} -> {b.get(k, '(absent)')!r}")
    return out


def _stored_point(folder: Path) -> dict[str, Any]:
    try:
        return json.loads((folder / "point.json").read_text())
    except (OSError, ValueError):
        return {}


def _prepare_root(root: Path, echo) -> None:
    """Create the sweep root, or check that an existing one is a sweep root of this tool."""
    if root.exists() and any(root.iterdir()):
        owner = read_owner(root)
        if owner is None:
            names = sorted(p.name for p in root.iterdir())
            more = f" and {len(names) - 6} more" if len(names) > 6 else ""
            raise FolderError(
                f"{root}: not a sweep root of cdpr-mc (it holds {', '.join(names[:6])}{more}); "
                "it is left as it is: choose another --out"
            )
        kind = owner.get("kind") or (read_complete(root) or {}).get("kind")
        if kind != "sweep":
            raise FolderError(
                f"{root}: holds a cdpr-mc {kind or 'unknown'} result, not a sweep; "
                "choose another --out"
            )
    else:
        root.mkdir(parents=True, exist_ok=True)
        write_owner(root, kind="sweep")
    clean_stale_tmp(root, echo=echo)


def run_sweep(
    config: StudyConfig,
    raw: dict[str, Any],
    root: Path,
    run_point: Callable[[StudyConfig, Path], dict[str, Any]],
    *,
    echo: Callable[[str], None] = print,
    recompute: bool = False,
    client=None,
    retries: int = 0,
) -> dict[str, Any]:
    """Run every unfinished point of a validated sweep into ``root`` (see the module doc).

    ``run_point(point_config, folder)`` writes one point's results into ``folder`` and
    returns a small summary dict; the markers and the move into place are done here.
    The root is locked for the whole sweep (a second sweep on it is refused).

    ``client``: a Dask client (`experiments._cluster.open_cluster`): the unfinished points
    run as futures on its workers (``run_point`` must be picklable), each published by its
    worker as above; ``retries``: how many times a point that raises is tried again.
    Without a client the points run here, in order.

    Raises:
        FolderError: ``root`` is not a sweep root of this tool (nothing is touched).
        StaleSweepError: finished points were computed with another config, and not
            ``recompute`` (nothing is touched; the message names the changed fields).
        LockedError: another process is writing into ``root``.

    Returns the sweep manifest.
    """
    root = check_output_path(root)
    sweep = config.sweep
    points = expand_sweep(sweep.grid, sweep.zip)
    pconfigs = [
        validate_data(
            apply_overrides(raw, p.overrides), config.source or "<sweep>", workspace=False
        )
        for p in points
    ]
    keys = [point_key(c) for c in pconfigs]
    with folder_lock(root, "the sweep root", echo=echo):
        _prepare_root(root, echo)
        status, stale = [], []
        for point, pconfig, key in zip(points, pconfigs, keys, strict=True):
            folder = root / point.name
            if not folder.exists():
                status.append("pending")
            elif not is_complete_result(folder):
                check_replaceable(folder)  # a foreign folder in the way: refused
                status.append("pending")
            else:
                stored = _stored_point(folder)
                if stored.get("key") == key:
                    status.append("complete")
                    continue
                if stored.get("format", 1) != RESULT_FORMAT:
                    diff = [f"result format {stored.get('format', 1)} -> {RESULT_FORMAT}"]
                else:
                    diff = changed_fields(stored.get("keyed_config", {}), keyed_config(pconfig))
                stale.append((point.name, diff or ["(the key differs)"]))
                status.append("stale")
        if stale and not recompute:
            lines = [f"  {name}: " + "; ".join(diff[:8]) for name, diff in stale]
            raise StaleSweepError(
                f"{root}: {len(stale)} finished point(s) were computed with another config "
                "(nothing was changed):\n"
                + "\n".join(lines)
                + "\nrerun with --recompute to replace them, or choose another --out"
            )
        for name, _ in stale:
            check_replaceable(root / name)
        names = {p.name for p in points}
        before = _tool_files(root)  # what the tool wrote here before (its report included)
        tool_dirs = {f.split("/")[0] for f in before if "/" in f}
        others = sorted(
            p.name
            for p in root.iterdir()
            if p.is_dir()
            and not p.name.startswith(".")
            and p.name not in names
            and p.name not in tool_dirs
        )
        if others:
            echo(f"left as they are (not points of this sweep): {', '.join(others)}")
        (root / COMPLETE_MARKER).unlink(missing_ok=True)
        manifest = manifest_base(config, kind="sweep")
        manifest["sweep"] = {"grid": sweep.grid, "zip": sweep.zip}
        manifest["points"] = []
        entries = manifest["points"]
        old = _previous_summaries(root / "manifest.json")
        for point, key, st in zip(points, keys, status, strict=True):
            entries.append(
                {
                    "index": point.index,
                    "name": point.name,
                    "overrides": point.overrides,
                    "key": key,
                    "status": "complete" if st == "complete" else "pending",
                }
            )
            if st == "complete" and point.name in old:
                entries[-1].update(old[point.name])
        write_json(root / "manifest.json", manifest)
        todo = []
        for point, pconfig, key, entry in zip(points, pconfigs, keys, entries, strict=True):
            if entry["status"] == "complete":
                echo(f"[{point.index + 1}/{len(points)}] {point.name}: done, unchanged, skipped")
            else:
                todo.append((point, pconfig, key, entry))
        if client is None:
            for point, pconfig, key, entry in todo:
                interrupt.check()  # a Ctrl-C swallowed during the last point
                echo(f"[{point.index + 1}/{len(points)}] {point.name}: running")
                t0 = time.perf_counter()
                summary = publish_point(run_point, point, pconfig, key, root, echo=echo)
                entry["status"] = "complete"
                entry["seconds"] = time.perf_counter() - t0
                entry["summary"] = summary
                write_json(root / "manifest.json", manifest)
        else:
            _run_on_cluster(client, todo, run_point, root, manifest, len(points), echo, retries)
        # the inventory: the tool's files only (a user's files in the root stay theirs)
        files = {f for f in before if (root / f).is_file()} | {OWNER_MARKER, "manifest.json"}
        for name in names:
            files |= {f"{name}/{f}" for f in _tool_files(root / name)}
        write_complete(root, "sweep", sorted(files))
    return manifest


def _tool_files(folder: Path) -> set[str]:
    """The files of a complete result folder that the tool wrote: its inventory and its
    completion marker (empty where it has none)."""
    done = read_complete(folder)
    if done is None:
        return set()
    return set(done.get("files", [])) | {COMPLETE_MARKER}


def publish_point(run_point, point, pconfig, key, root: Path, *, echo=None):
    """Compute one point into a temporary folder of ``root`` and move it into place as
    ``root/NAME`` (`experiments._store.publish_folder`): the point is complete or absent,
    never half-written, in whichever process (or Dask worker) this runs. Returns the
    point's summary."""

    def fill(tmp):
        summary = run_point(pconfig, tmp)
        write_json(
            tmp / "point.json",
            {
                "point": dataclasses.asdict(point),
                "key": key,
                "format": RESULT_FORMAT,
                "config": resolved_dict(pconfig),
                "keyed_config": keyed_config(pconfig),
            },
        )
        return summary

    return publish_folder(Path(root) / point.name, fill, replace=True, echo=echo)


def _timed_point(run_point, point, pconfig, key, root):
    """`publish_point` on a Dask worker: (summary, seconds, worker address)."""
    from distributed import get_worker  # deferred: Dask only for --cluster

    t0 = time.perf_counter()
    summary = publish_point(run_point, point, pconfig, key, root)
    try:
        where = get_worker().address
    except ValueError:
        where = "?"
    return summary, time.perf_counter() - t0, where


def _run_on_cluster(client, todo, run_point, root, manifest, n_points, echo, retries) -> None:
    """The unfinished points as futures on the workers of ``client``; the manifest is
    updated as each point is published. A point whose worker dies is run again on another
    worker by the scheduler (at most ``distributed.scheduler.allowed-failures`` times); a
    point that fails stops the sweep: the points not started are cancelled, the finished
    ones are kept (a rerun resumes)."""
    from distributed import as_completed  # deferred: Dask only for --cluster

    futures = {}
    for point, pconfig, key, entry in todo:
        fut = client.submit(
            _timed_point,
            run_point,
            point,
            pconfig,
            key,
            root,
            pure=False,
            retries=retries,
            key=f"cdpr-point-{point.name}-{key}-{time.time_ns()}",
        )
        futures[fut] = (point, entry)
        echo(f"[{point.index + 1}/{n_points}] {point.name}: submitted")
    done = as_completed(list(futures))
    try:
        for fut in done:
            point, entry = futures[fut]
            if fut.status != "finished":
                fut.result()  # raises the point's error
            summary, seconds, where = fut.result()
            entry["status"] = "complete"
            entry["seconds"] = seconds
            entry["summary"] = summary
            write_json(root / "manifest.json", manifest)
            echo(f"[{point.index + 1}/{n_points}] {point.name}: done on {where} ({seconds:.1f} s)")
            interrupt.check()  # a Ctrl-C swallowed while waiting: the rest are cancelled
    except BaseException:
        client.cancel(list(futures))
        raise
