"""The robot of a study, checked without JAX and reported at its own file and line.

A robot file (``configs/robots/*.yaml`` or a path) is parsed with its line numbers, its
keys are checked against those of ``cdpr_jax.load_robot`` (unknown keys, duplicates, types,
NaN and infinities, ranges), the inline fields of the study replace the file's, and the
merged robot is checked as a whole: point counts, per-cable lists, tension bounds, at least
`MIN_CABLES` cables (the engine does not support robots with fewer yet), no two identical
cables, no coincident or collinear attachment points. Each problem is reported where its
value was written: the robot file's line for a field of the file, the study's line for an
inline field.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError, field_validator

from ._schema import NonNegFloat, PosFloat, Vec3, exponent_text
from ._shipped import robot_file

__all__ = ["RobotFileModel", "RobotInfo", "check_robot", "MIN_CABLES"]

# The engine's static model needs a full-rank wrench matrix at every pose: 6 cables at
# least. Under-constrained suspended robots (fewer cables, the platform hanging in the
# equilibrium gravity picks) are a legitimate family, not supported yet.
MIN_CABLES = 6


def _number(name: str, x: Any) -> float:
    """A number as the study's schema reads one (`experiments._schema.Number`): an int or a
    float, or the exponent text YAML 1.1 reads as a string (``5.0e4``); ``".inf"`` is +inf.
    A bool or any other text is refused."""
    x = exponent_text(x)
    if isinstance(x, str) and x.strip().lower() in (".inf", "+.inf"):
        return math.inf
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise ValueError(f"{name} must be a number or a list of numbers, got {x!r}")
    return float(x)


def _per_cable(name: str, v: Any, *, positive: bool, allow_inf: bool) -> Any:
    if v is None:
        return v
    scalar = not isinstance(v, list | tuple)
    vals = [_number(name, x) for x in ([v] if scalar else v)]
    for x in vals:
        if math.isnan(x) or (math.isinf(x) and not (allow_inf and x > 0)):
            raise ValueError(f"{name} must be finite{' or +inf' if allow_inf else ''}, got {x}")
        if positive and not x > 0:
            raise ValueError(f"{name} must be > 0, got {x}")
        if not positive and x < 0:
            raise ValueError(f"{name} must be >= 0, got {x}")
    return vals[0] if scalar else vals


class RobotFileModel(BaseModel):
    """The keys of a robot file (``cdpr_jax.load_robot``), all optional here: the study's
    inline fields may supply what the file lacks."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)  # as the study's

    name: str | None = None
    source: str | None = None
    notes: str | None = None
    exit_points: list[Vec3] | None = None
    platform_points: list[Vec3] | None = None
    mass: PosFloat | None = None
    centre_of_mass: Vec3 | None = None
    gravity: NonNegFloat | None = None
    stiffness: Any = None
    tension_min: Any = None
    tension_max: Any = None

    @field_validator("stiffness")
    @classmethod
    def _k(cls, v):
        return _per_cable("stiffness (N/m)", v, positive=True, allow_inf=False)

    @field_validator("tension_min")
    @classmethod
    def _tmin(cls, v):
        return _per_cable("tension_min (N)", v, positive=False, allow_inf=False)

    @field_validator("tension_max")
    @classmethod
    def _tmax(cls, v):
        return _per_cable("tension_max (N)", v, positive=True, allow_inf=True)


@dataclasses.dataclass(frozen=True)
class RobotInfo:
    """The merged robot (NumPy), for the checks that follow."""

    exit_points: np.ndarray
    platform_points: np.ndarray
    where: dict[str, tuple[str, int | None, str]]  # field -> (file, line, path)
    # the cables' rated tensions (m,) N (default 0 and +inf)
    tension_min: np.ndarray | None = None
    tension_max: np.ndarray | None = None


def check_robot(config, study_file: str, study_lines, add, parse) -> RobotInfo | None:
    """Check the robot of ``config`` (only its ``robot`` and ``source`` are read); report each
    problem with ``add(file, line, path, message)``. ``parse(data, file)`` returns (data,
    LineMap, issues) of a file's bytes. Returns the merged robot when it is usable, else
    None."""
    rc = config.robot
    inline = rc.overrides()

    def at_study(field: str | None) -> tuple[str, int | None, str]:
        loc = ("robot",) if field is None else ("robot", field)
        return study_file, study_lines.line(loc), ".".join(loc)

    try:
        path = robot_file(config)
    except ValueError as exc:
        add(*at_study(None), str(exc))
        return None
    where: dict[str, tuple[str, int | None, str]] = {k: at_study(k) for k in inline}
    data: dict[str, Any] = {}
    ok = True
    if path is not None:
        file = str(path)
        try:
            text = path.read_bytes()  # decoded by `parse`: not UTF-8 is an issue
        except OSError as exc:
            add(*at_study("file"), f"robot file {path}: cannot read ({exc.strerror})")
            return None
        raw, lines, parse_issues = parse(text, file)
        for issue in parse_issues:
            add(issue.file, issue.line, issue.path, issue.message)
            ok = False
        if raw is None and not parse_issues:
            add(file, 1, "", "empty robot file: expected a mapping of robot fields")
            return None
        if raw is not None and not isinstance(raw, dict):
            add(file, 1, "", f"a robot file must be a mapping of fields, got {type(raw).__name__}")
            return None
        if raw is not None:
            try:
                model = RobotFileModel.model_validate(raw)
            except ValidationError as exc:
                ok = False
                for err in exc.errors():
                    loc = tuple(err["loc"])
                    msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
                    msg = msg.removeprefix("Value error, ")
                    if err["type"] not in ("value_error", "extra_forbidden") and not isinstance(
                        err.get("input"), dict | list
                    ):
                        msg += f" (got {err.get('input')!r})"
                    add(file, lines.line(loc), ".".join(str(p) for p in loc), msg)
                model = None
            if model is not None:
                data = {k: v for k, v in model.model_dump().items() if v is not None}
                for k in data:
                    where.setdefault(k, (file, lines.line((k,)), k))
    if not ok:
        return None
    data.update(inline)
    required = ("exit_points", "platform_points", "mass", "stiffness")
    missing = [k for k in required if k not in data]
    if missing:
        loc = (str(path), 1, "") if path is not None else at_study(None)
        add(*loc, f"the robot needs the field(s) {missing} (in the robot file or inline)")
        return None
    a = np.asarray(data["exit_points"], dtype=float)
    b = np.asarray(data["platform_points"], dtype=float)
    m = len(a)
    bad = False
    if len(b) != m:
        add(
            *where["platform_points"],
            f"{len(b)} platform_points for {m} exit_points: one of each per cable",
        )
        return None
    for k in ("stiffness", "tension_min", "tension_max"):
        v = data.get(k)
        if isinstance(v, list | tuple) and len(v) != m:
            add(*where[k], f"{len(v)} values for a robot of {m} cables (give one, or {m})")
            bad = True
    if not bad and "tension_max" in data:
        tmin = np.broadcast_to(np.asarray(data.get("tension_min", 0.0), float), (m,))
        tmax = np.broadcast_to(np.asarray(data["tension_max"], float), (m,))
        if np.any(tmax <= tmin):
            i = int(np.argmax(tmax <= tmin))
            add(
                *where["tension_max"],
                f"tension_max must exceed tension_min (cable {i + 1}: {tmax[i]:g} N <= "
                f"{tmin[i]:g} N)",
            )
            bad = True
    if m < MIN_CABLES:
        add(
            *where["exit_points"],
            f"the robot has {m} cable(s); cdpr-jax needs at least {MIN_CABLES} for now: robots "
            "with fewer cables (under-constrained, the platform hanging where gravity puts it) "
            "are not supported by the engine yet, and every sample of such a study would be lost",
        )
        bad = True
    ab = np.concatenate([a, b], axis=1)
    _, first, counts = np.unique(ab, axis=0, return_index=True, return_counts=True)
    if np.any(counts > 1):
        dup = sorted(int(i) + 1 for i in first[counts > 1])
        add(
            *where["platform_points"],
            f"identical cables: cable(s) {dup} repeat another's exit and platform points",
        )
        bad = True
    for field, pts, what in (
        ("platform_points", b, "platform"),
        ("exit_points", a, "base"),
    ):
        msg = _degenerate(pts, np.max(np.abs(np.concatenate([a, b]))) or 1.0)
        if msg:
            add(*where[field], f"degenerate geometry: the {what} attachment points {msg}")
            bad = True
    if bad:
        return None
    rated = [
        np.broadcast_to(np.asarray(data.get(k, default), float), (m,)).copy()
        for k, default in (("tension_min", 0.0), ("tension_max", math.inf))
    ]
    return RobotInfo(a, b, where, *rated)


def _degenerate(pts: np.ndarray, scale: float) -> str | None:
    """'all coincide' / 'are collinear' when the points span no plane (the cables could not
    hold the platform's orientation), else None."""
    if len(pts) < 2:
        return None
    s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    tol = 1e-9 * scale * math.sqrt(len(pts))
    if s[0] <= tol:
        return (
            f"all coincide (at {np.round(pts[0], 6).tolist()} m): the cables cannot exert a "
            "moment on the platform"
        )
    if s[1] <= tol:
        return "are collinear: the cables cannot exert a moment about that line"
    return None
