"""Sweeps: a ``sweep:`` block expands one study into points, one result folder per point.

``grid`` takes the cartesian product of its lists; ``zip`` takes its lists together (equal
lengths); with both, the zip group is one more axis of the grid (the grid varies slowest, in
the order written). Keys are dotted field paths of the study (``controller.dt2``,
``uncertainty.stiffness.fraction``, ``robot.stiffness``).

Point names are stable: ``p{index:03d}_{label}={value}_...`` with the label the last path
component (the full path when two swept paths end alike), e.g. ``p000_fraction=0.02_dt2=0.001``.

On disk (`run_sweep`): ``ROOT/manifest.json`` and one folder per point. A point is computed
in a temporary sibling folder ``ROOT/.tmp-NAME-PID``, its completion marker ``_COMPLETE`` is
written last, and the folder is moved into place with ``os.replace``: an interrupted run
leaves no half-written point, and a rerun skips the points whose folder has the marker.
Points run in order in one process, so points that differ only in traced values (gains,
spreads, error ranges, stiffness) reuse one compiled program.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import re
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ._schema import StudyConfig
from ._store import COMPLETE_MARKER

__all__ = ["SweepPoint", "expand_sweep", "run_sweep", "COMPLETE_MARKER"]


@dataclasses.dataclass(frozen=True)
class SweepPoint:
    """One point: its index, stable name, and the field values it sets."""

    index: int
    name: str
    overrides: dict[str, Any]


def _fmt(v: Any) -> str:
    s = f"{v:g}" if isinstance(v, float) else str(v)
    return re.sub(r"[^A-Za-z0-9.+-]+", "-", s).strip("-") or "x"


def _labels(paths: list[str]) -> dict[str, str]:
    last = [p.split(".")[-1] for p in paths]
    return {p: (l if last.count(l) == 1 else p) for p, l in zip(paths, last, strict=True)}


def expand_sweep(grid: dict[str, list[Any]], zipped: dict[str, list[Any]]) -> list[SweepPoint]:
    """All points of a sweep, in order (see the module docstring)."""
    axes: list[list[dict[str, Any]]] = [[{p: v} for v in vals] for p, vals in grid.items()]
    if zipped:
        n = len(next(iter(zipped.values())))
        axes.append([{p: vals[i] for p, vals in zipped.items()} for i in range(n)])
    paths = [*grid, *zipped]
    labels = _labels(paths)
    points = []
    for i, combo in enumerate(itertools.product(*axes)):
        overrides: dict[str, Any] = {}
        for part in combo:
            overrides.update(part)
        label = "_".join(f"{labels[p]}={_fmt(overrides[p])}" for p in paths)
        points.append(SweepPoint(i, f"p{i:03d}_{label}", overrides))
    return points


def apply_overrides(data: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """A deep copy of a raw study mapping with dotted paths set (the sweep block removed)."""
    out = copy.deepcopy(data)
    out.pop("sweep", None)
    if isinstance(out.get("robot"), str):
        out["robot"] = {"file": out["robot"]}
    for path, value in overrides.items():
        node = out
        parts = path.split(".")
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        node[parts[-1]] = value
    return out


def check_sweep(config: StudyConfig, raw: dict[str, Any], issues, *, workspace: bool) -> None:
    """Validate every point of the sweep (errors name the sweep entry and its line)."""
    from ._config import ConfigError, validate_data

    sweep = config.sweep
    for block_name, block in (("grid", sweep.grid), ("zip", sweep.zip)):
        for path in block:
            if not _known_path(path):
                issues.add(("sweep", block_name, path), f"unknown field path {path!r}")
    if issues.items:
        return
    where = {p: ("sweep", "grid", p) for p in sweep.grid} | {
        p: ("sweep", "zip", p) for p in sweep.zip
    }
    for point in expand_sweep(sweep.grid, sweep.zip):
        data = apply_overrides(raw, point.overrides)
        try:
            validate_data(data, config.source or "<sweep>", workspace=workspace)
        except ConfigError as exc:
            for issue in exc.issues:
                hit = next((p for p in point.overrides if issue.path.startswith(p)), None)
                loc = where[hit] if hit else tuple(issue.path.split("."))
                issues.add(loc, f"sweep point {point.name}: {issue.path}: {issue.message}")


def _known_path(path: str) -> bool:
    from pydantic import BaseModel

    models: list[Any] = [StudyConfig]
    for part in path.split("."):
        nxt = []
        for model in models:
            if not (isinstance(model, type) and issubclass(model, BaseModel)):
                continue
            field = model.model_fields.get(part)
            if field is None or part == "source":
                continue
            nxt.extend(_models_in(field.annotation))
        if not nxt:
            return False
        models = nxt
    return True


def _models_in(annotation: Any) -> list[Any]:
    import typing

    args = typing.get_args(annotation)
    if not args:
        return [annotation]
    out = []
    for a in args:
        out.extend(_models_in(a))
    return out


# ------------------------------------------------------------------ running


def _previous_summaries(path: Path) -> dict[str, dict[str, Any]]:
    import json

    try:
        points = json.loads(path.read_text()).get("points", [])
    except (OSError, ValueError):
        return {}
    return {
        e["name"]: {k: e[k] for k in ("seconds", "summary") if k in e}
        for e in points
        if isinstance(e, dict) and "name" in e
    }


def _clean_stale(root: Path) -> None:
    for p in root.glob(".tmp-*"):
        shutil.rmtree(p, ignore_errors=True)


def is_complete(folder: Path) -> bool:
    return (folder / COMPLETE_MARKER).is_file()


def run_sweep(
    config: StudyConfig,
    raw: dict[str, Any],
    root: Path,
    run_point: Callable[[StudyConfig, Path], dict[str, Any]],
    *,
    echo: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run every unfinished point of a validated sweep into ``root`` (see the module doc).

    ``run_point(point_config, folder)`` writes one point's results into ``folder`` and
    returns a small summary dict; the marker and the move into place are done here.
    Returns the sweep manifest.
    """
    from ._config import resolved_dict, validate_data
    from ._store import manifest_base, publish_folder, write_json

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    _clean_stale(root)
    sweep = config.sweep
    points = expand_sweep(sweep.grid, sweep.zip)
    manifest = manifest_base(config, kind="sweep")
    manifest["sweep"] = {"grid": sweep.grid, "zip": sweep.zip}
    manifest["points"] = []
    entries = manifest["points"]
    old = _previous_summaries(root / "manifest.json")
    for point in points:
        entries.append(
            {
                "index": point.index,
                "name": point.name,
                "overrides": point.overrides,
                "status": "complete" if is_complete(root / point.name) else "pending",
            }
        )
        if entries[-1]["status"] == "complete" and point.name in old:
            entries[-1].update(old[point.name])
    write_json(root / "manifest.json", manifest)
    for point, entry in zip(points, entries, strict=True):
        final = root / point.name
        if is_complete(final):
            echo(f"[{point.index + 1}/{len(points)}] {point.name}: done, skipped")
            continue
        echo(f"[{point.index + 1}/{len(points)}] {point.name}: running")
        pconfig = validate_data(
            apply_overrides(raw, point.overrides), config.source or "<sweep>", workspace=False
        )
        t0 = time.perf_counter()

        def fill(tmp, point=point, pconfig=pconfig):
            summary = run_point(pconfig, tmp)
            write_json(
                tmp / "point.json",
                {"point": dataclasses.asdict(point), "config": resolved_dict(pconfig)},
            )
            return summary

        summary = publish_folder(final, fill)
        entry["status"] = "complete"
        entry["seconds"] = time.perf_counter() - t0
        entry["summary"] = summary
        write_json(root / "manifest.json", manifest)
    return manifest
