"""Sweep points: the expansion of a ``sweep:`` block into points, their stable names, and the
raw study mapping of each point (the naming rules: `experiments._sweep`).
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import math
import re
import typing
from typing import Any

from pydantic import BaseModel

from ._schema import StudyConfig

__all__ = ["SweepPoint", "expand_sweep", "apply_overrides", "known_path"]


@dataclasses.dataclass(frozen=True)
class SweepPoint:
    """One point: its index, stable name, and the field values it sets."""

    index: int
    name: str
    overrides: dict[str, Any]


def _fmt(v: Any) -> str:
    """A value in a point name: signs and every digit kept (``repr`` of a float, the
    shortest text that reads back to it, without a trailing ``.0``); list items joined by
    commas."""
    if isinstance(v, list | tuple):
        return ",".join(_fmt(x) for x in v) or "x"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        s = repr(v)
        return s[:-2] if s.endswith(".0") else s
    s = str(v)
    return re.sub(r"[^A-Za-z0-9.+,-]+", "_", s).strip("_") or "x"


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


def known_path(path: str) -> bool:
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
    args = typing.get_args(annotation)
    if not args:
        return [annotation]
    out = []
    for a in args:
        out.extend(_models_in(a))
    return out
