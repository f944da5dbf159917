"""Study YAML files -> validated `StudyConfig` -> cdpr_jax objects.

`load_config` reads a file (UTF-8) with `load_yaml` (PyYAML's safe loader with YAML 1.2's
booleans), validates every top-level block,
runs the physical checks and (optionally) the workspace check, and raises one `ConfigError`
listing every problem as ``file:line: field.path: message``. Line numbers come from the
composed YAML node tree (``yaml.compose``). Nothing is run or written for an invalid file.

JAX is imported only by the workspace check and by `build`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import TypeAdapter, ValidationError

import cdpr_jax  # its names load on first use: JAX only when a check or `build` needs it
from cdpr_jax.settings import OPTIONS, ControllerSettings

from ._estimate import extrapolate, gib
from ._points import apply_overrides, expand_sweep, known_path
from ._robotcheck import check_robot
from ._schema import REQUIRED, SECTIONS, StudyConfig
from ._shipped import robot_file

__all__ = ["ConfigError", "ConfigIssue", "Built", "load_config", "validate_data", "build"]

WORKSPACE_WAYPOINTS = 50
_TOP_KEYS = (*SECTIONS, "name", "description", "seed")
_ADAPTERS = {name: TypeAdapter(model) for name, model in SECTIONS.items()}


@dataclasses.dataclass(frozen=True)
class ConfigIssue:
    """One problem: file, 1-based line (None if unknown), dotted field path, message."""

    file: str
    line: int | None
    path: str
    message: str

    def __str__(self) -> str:
        where = f"{self.file}:{self.line}" if self.line else self.file
        return f"{where}: {self.path or '(document)'}: {self.message}"


class ConfigError(ValueError):
    """Every problem of one study file (and of its robot file), reported at once
    (``.issues``)."""

    def __init__(self, issues: list[ConfigIssue], file: str | None = None):
        self.issues = list(issues)
        file = file or (self.issues[0].file if issues else None)
        head = f"{len(self.issues)} error(s) in {file}" if issues else "invalid"
        super().__init__("\n".join([head, *(f"  {i}" for i in self.issues)]))


# ------------------------------------------------------------------ YAML line numbers


class LineMap:
    """Dotted field path -> 1-based line of its key in the YAML text."""

    def __init__(self, root: yaml.Node | None):
        self.root = root

    def line(self, loc: tuple[Any, ...] | list[Any]) -> int | None:
        node, line = self.root, (self.root.start_mark.line + 1 if self.root else None)
        for part in loc:
            if isinstance(node, yaml.MappingNode):
                for k, v in node.value:
                    if k.value == str(part):
                        node, line = v, k.start_mark.line + 1
                        break
                # A part that is not a key (a union tag of pydantic) is skipped.
            elif isinstance(node, yaml.SequenceNode) and isinstance(part, int):
                if 0 <= part < len(node.value):
                    node = node.value[part]
                    line = node.start_mark.line + 1
            else:
                break
        return line


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2's booleans: true and false (True, TRUE, False,
    FALSE) only. YAML 1.1's yes / no / on / off / y / n stay text, so that `name: no` is a
    name and `locate_events: yes` is refused by the strict schema (a boolean field takes
    true or false) instead of silently read as a boolean."""


_BOOL = "tag:yaml.org,2002:bool"
_Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != _BOOL]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(
    _BOOL, re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF")
)


def load_yaml(text: str) -> Any:
    """The data of a config's YAML text, as every reader of a config reads it (`_Loader`)."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 (a safe loader)


def parse_yaml(text: str | bytes, file: str) -> tuple[Any, LineMap, list[ConfigIssue]]:
    """(data, line map, issues) of a YAML text (or of a file's bytes, UTF-8): bytes that are
    not UTF-8 and malformed YAML (data None), duplicate keys (YAML itself would keep the last
    value silently) are issues."""
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            return None, LineMap(None), [_not_utf8(exc, file)]
    try:
        root = yaml.compose(text, Loader=_Loader)
        data = load_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        line = mark.line + 1 if mark is not None else None
        return None, LineMap(None), [ConfigIssue(file, line, "", f"malformed YAML: {problem}")]
    return data, LineMap(root), _duplicate_keys(root, file)


def _not_utf8(exc: UnicodeDecodeError, file: str) -> ConfigIssue:
    """The issue of bytes that are not UTF-8, at the line and column of the first bad byte."""
    data, start = exc.object, exc.start
    line = data.count(b"\n", 0, start) + 1
    column = start - (data.rfind(b"\n", 0, start) + 1) + 1
    return ConfigIssue(
        file,
        line,
        "",
        f"not UTF-8 text (byte 0x{data[start]:02x} at line {line}, column {column}: "
        f"{exc.reason}); save the file as UTF-8",
    )


def _duplicate_keys(root: yaml.Node | None, file: str) -> list[ConfigIssue]:
    out: list[ConfigIssue] = []

    def walk(node, path):
        if isinstance(node, yaml.MappingNode):
            seen: dict[str, int] = {}
            for k, v in node.value:
                key = str(k.value)
                line = k.start_mark.line + 1
                if key in seen:
                    out.append(
                        ConfigIssue(
                            file,
                            line,
                            ".".join([*path, key]),
                            f"duplicate key (first at line {seen[key]}); give each key once",
                        )
                    )
                else:
                    seen[key] = line
                walk(v, [*path, key])
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                walk(v, [*path, str(i)])

    walk(root, [])
    return out


def _parse(text: str, file: str) -> tuple[Any, LineMap]:
    data, lines, issues = parse_yaml(text, file)
    if issues and data is None:
        raise ConfigError(issues)
    return data, lines, issues


# ------------------------------------------------------------------ validation


class _Issues:
    def __init__(self, file: str, lines: LineMap):
        self.file, self.lines, self.items = file, lines, []

    def add(self, loc: tuple[Any, ...], message: str, line_loc: tuple[Any, ...] | None = None):
        path = ".".join(str(p) for p in loc if not _is_union_tag(p))
        issue = ConfigIssue(self.file, self.lines.line(line_loc or loc), path, message)
        if issue not in self.items:
            self.items.append(issue)

    def add_at(self, file: str, line: int | None, path: str, message: str):
        """An issue of another file (the robot file) or at a known line."""
        issue = ConfigIssue(file, line, path, message)
        if issue not in self.items:
            self.items.append(issue)


def _is_union_tag(part: Any) -> bool:
    return isinstance(part, str) and (part in ("circle", "line", "via_points") or "[" in part)


def _pydantic_message(err: dict[str, Any]) -> str:
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        return "unknown key"
    if err["type"] == "missing":
        return "required field missing"
    if err["type"] == "bool_type":
        msg += ": true or false"
    inp = err.get("input")
    if err["type"] not in ("value_error",) and not isinstance(inp, dict | list):
        msg += f" (got {inp!r})"
    if err["type"] in ("int_type", "float_type") and isinstance(inp, str) and _numeric(inp):
        msg += "; a quoted number is text: write it without quotes"
    return msg


def _numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _without_union_noise(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The errors of a field of two forms (one number or a list of them: a union of types)
    without those that only say the value is not of the other form: a list given to the
    number form, a value that is not a list given to the list form."""

    def union(err) -> tuple | None:
        """The field path of the err's union of types (up to its form's tag), else None."""
        for n, part in enumerate(err["loc"]):
            if isinstance(part, str) and "[" in part:
                return err["loc"][:n]
        return None

    forms: dict[tuple, int] = {}
    for err in errors:
        if union(err) is not None:
            forms[union(err)] = forms.get(union(err), 0) + 1

    def noise(err) -> bool:
        field = union(err)
        if field is None or forms[field] < 2:
            return False
        inp = err.get("input")
        if err["type"] in ("list_type", "tuple_type"):
            return not isinstance(inp, list | tuple)
        whole = len(err["loc"]) == len(field) + 1  # the value itself, not one of its items
        return whole and err["type"] in ("float_type", "int_type") and isinstance(inp, list)

    return [err for err in errors if not noise(err)]


def validate_data(
    data: Any,
    file: str,
    lines: LineMap | None = None,
    *,
    workspace: bool = True,
    issues_before: list[ConfigIssue] | None = None,
) -> StudyConfig:
    """Validate a parsed study mapping; raise `ConfigError` with every problem found.

    The blocks are checked one by one, the robot (and its file) whenever the ``robot`` block
    is valid, and the checks that need JAX (``workspace``) whenever the blocks they read
    are valid, so that an error in one block does not hide the errors of another.
    """
    lines = lines or LineMap(None)
    issues = _Issues(file, lines)
    for issue in issues_before or []:
        issues.items.append(issue)
    if not isinstance(data, dict):
        issues.add((), f"a study file must be a mapping of blocks, got {type(data).__name__}")
        raise ConfigError(issues.items, file)
    for key in data:
        if key not in _TOP_KEYS:
            issues.add((key,), f"unknown key; allowed: {list(_TOP_KEYS)}")
    for key in REQUIRED:
        if key not in data:
            issues.add((key,), "required block missing")
    sections: dict[str, Any] = {}
    for name, adapter in _ADAPTERS.items():
        if name not in data or (data[name] is None and name in ("montecarlo", "sweep")):
            continue
        try:
            sections[name] = adapter.validate_python(data[name])
        except ValidationError as exc:
            for err in _without_union_noise(exc.errors()):
                issues.add((name, *err["loc"]), _pydantic_message(err))
    for key in ("name", "description"):
        if data.get(key) is not None and not isinstance(data[key], str):
            issues.add((key,), f"must be a string, got {data[key]!r}")
    seed = data.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool):
        issues.add(("seed",), f"must be an integer, got {seed!r}")
        seed = 0
    elif not -(2**63) <= seed < 2**63:
        issues.add(("seed",), f"must be a 64-bit integer, got {seed}")
        seed = 0
    invalid = {k for k in SECTIONS if k in data and k not in sections}
    # The study as a whole (None while a required block is missing or invalid).
    config = None
    if all(k in sections for k in REQUIRED):
        config = StudyConfig(
            **sections,
            name=data.get("name") if isinstance(data.get("name"), str) else None,
            description=data["description"] if isinstance(data.get("description"), str) else None,
            seed=seed,
            source=file,
        )
    # Every check below runs whenever the blocks it reads are valid, whatever the others
    # hold, so that an error in one block does not hide those of another.
    blocks = _valid_blocks(sections, invalid)
    robot, robot_ok = None, False
    if "robot" in sections:
        n_before = len(issues.items)
        # check_robot reads only the robot block and where the study file is
        study = config or StudyConfig.model_construct(robot=sections["robot"], source=file)
        robot = check_robot(study, file, lines, issues.add_at, parse_yaml)
        robot_ok = robot is not None and len(issues.items) == n_before
    _physical_checks(blocks, config, issues, robot)
    if "sweep" in sections:
        check_sweep_paths(sections["sweep"], issues)
    # The checks of the study as a whole need every block they read valid: the workspace
    # check (JAX) the robot, trajectory, controller and uncertainty; the tuning checks the
    # controller and uncertainty (and, for their workspace probe, a study without errors);
    # the sweep's points a study without errors (a point would repeat the study's errors).
    blocking = ("robot", "trajectory", "controller", "uncertainty", "")
    clean = robot_ok and not any(i.path.split(".")[0] in blocking for i in issues.items)
    if config is not None:
        if clean and workspace:
            _workspace_check(config, issues, robot)
        if config.tune is not None and not invalid & {"controller", "uncertainty"}:
            check_tune(config, issues, workspace=workspace)
        if config.sweep is not None and not issues.items:
            check_sweep(config, data, issues, workspace=workspace)
    if issues.items:
        raise ConfigError(issues.items, file)
    return config


def _valid_blocks(sections: dict[str, Any], invalid: set[str]) -> dict[str, Any]:
    """The study's valid blocks by name, with the defaults of the optional blocks not given;
    an invalid block (and a required one not given) is left out."""
    out = dict(sections)
    for name, field in StudyConfig.model_fields.items():
        if name in SECTIONS and name not in sections and name not in invalid:
            if not field.is_required():
                out[name] = field.get_default(call_default_factory=True)
    return out


def load_config(path: str | Path, *, workspace: bool = True) -> StudyConfig:
    """Read and validate a study YAML file (see ``docs/experiments.md``).

    Args:
        path: the file.
        workspace: also check that the trajectory stays in the static workspace
            (imports JAX; ~1 s).

    Raises:
        ConfigError: listing every problem as ``file:line: field.path: message``.
    """
    file = str(path)
    try:
        text = Path(path).read_bytes()  # decoded by parse_yaml: not UTF-8 is an issue
    except OSError as exc:
        raise ConfigError([ConfigIssue(file, None, "", f"cannot read: {exc.strerror}")]) from None
    data, lines, issues = _parse(text, file)
    return validate_data(data, file, lines, workspace=workspace, issues_before=issues)


def check_sweep_paths(sweep, issues) -> None:
    """Every swept path is a field of the study (`sweep` a valid SweepConfig)."""
    for block_name, block in (("grid", sweep.grid), ("zip", sweep.zip)):
        for path in block:
            if not known_path(path):
                issues.add(("sweep", block_name, path), f"unknown field path {path!r}")


def check_sweep(config: StudyConfig, raw: dict[str, Any], issues, *, workspace: bool) -> None:
    """Validate every point of the sweep of a valid study: each error is reported at the
    sweep entry of the field it is about, with the point's name (its swept values)."""
    sweep = config.sweep
    source = config.source or "<sweep>"
    where = {p: ("sweep", "grid", p) for p in sweep.grid} | {
        p: ("sweep", "zip", p) for p in sweep.zip
    }
    for point in expand_sweep(sweep.grid, sweep.zip):
        data = apply_overrides(raw, point.overrides)
        try:
            validate_data(data, source, workspace=workspace)
        except ConfigError as exc:
            for issue in exc.issues:
                # The entry whose field the issue is about: the issue's field within the
                # entry's, or the entry's within the issue's (a workspace issue at
                # `trajectory` of a swept `trajectory.radius`). Else the point's first entry:
                # the study itself is valid, so the point's values made the issue.
                related = [p for p in point.overrides if _same_branch(p, issue.path)]
                hit = related[0] if related else next(iter(point.overrides))
                at = f" (at {str(issue).split(': ')[0]})" if issue.file != source else ""
                issues.add(
                    where[hit], f"sweep point {point.name}: {issue.path}{at}: {issue.message}"
                )


def _same_branch(a: str, b: str) -> bool:
    """Whether one dotted field path is the other or lies within it."""
    return a == b or a.startswith(f"{b}.") or b.startswith(f"{a}.")


def _multiple(a: float, b: float) -> bool:
    r = a / b
    return round(r) >= 1 and abs(r - round(r)) <= 1e-9 * max(r, 1.0)


def check_tune(config: StudyConfig, issues, *, workspace: bool = True) -> None:
    """Cross-field checks of the `tune` block (`issues.add(loc, message)`): each variable
    applies to the study (a gain of its inner law, one assumed stiffness for every cable, a
    start value for a velocity limit the study does not have), and, with
    `workspace`, that tau_min's upper bound keeps the trajectory in the static workspace and
    that stiffness_assumed's lower bound commands positive rest lengths."""
    t = config.tune
    c = config.controller
    u = config.uncertainty
    for name, v in t.variables.items():
        loc = ("tune", "variables", name)
        if name == "proportional_gain" and c.law != "proportional":
            issues.add(loc, f"the inner law is {c.law!r}; proportional_gain needs 'proportional'")
        if name == "velocity_gain" and c.law != "velocity":
            issues.add(loc, f"the inner law is {c.law!r}; velocity_gain needs 'velocity'")
        if name != "tau_min" and v.lower <= 0:
            issues.add((*loc, "lower"), f"must be > 0, got {v.lower:g}")
        if name == "tau_min":
            if v.lower < 0:
                issues.add((*loc, "lower"), f"must be >= 0 N, got {v.lower:g}")
            if not v.upper < c.tau_max:
                issues.add((*loc, "upper"), f"must be below controller.tau_max = {c.tau_max:g} N")
            pe = u.initial_pose_error
            if pe.distribution != "none" and (pe.position > 0 or pe.orientation > 0):
                issues.add(
                    loc,
                    "not a variable of a study with uncertainty.initial_pose_error (the "
                    "perturbed start's tensions are computed with the study's own tau_min)",
                )
        if name == "stiffness_assumed":
            sa = u.stiffness_assumed
            if isinstance(sa, list) and len(set(sa)) > 1:
                issues.add(loc, "uncertainty.stiffness_assumed differs per cable; give one value")
        if name == "velocity_limit" and v.initial is None and not math.isfinite(c.velocity_limit):
            issues.add(loc, "controller.velocity_limit is inf: give `initial`")
    if workspace and "tau_min" in t.variables and not issues.items:
        upper = t.variables["tau_min"].upper
        probe = config.model_copy(update={"controller": c.model_copy(update={"tau_min": upper})})
        found = _Issues(issues.file, issues.lines)
        _workspace_check(probe, found)
        for issue in found.items:
            issues.add(
                ("tune", "variables", "tau_min", "upper"),
                f"tau_min = {upper:g} N: the trajectory {issue.message}",
            )
    if workspace and "stiffness_assumed" in t.variables and not issues.items:
        # the smallest assumed stiffness commands the shortest rest lengths (l0 = rho - tau / K)
        lower = t.variables["stiffness_assumed"].lower
        softest = u.model_copy(update={"stiffness_assumed": lower})
        found = _Issues(issues.file, issues.lines)
        _workspace_check(config.model_copy(update={"uncertainty": softest}), found)
        for issue in found.items:
            issues.add(
                ("tune", "variables", "stiffness_assumed", "lower"),
                f"stiffness_assumed = {lower:g} N/m: {issue.message}",
            )


def _physical_checks(blocks: dict[str, Any], config: StudyConfig | None, issues, robot) -> None:
    """Cross-field checks that need no JAX, each of the valid blocks it reads (`blocks`, see
    `_valid_blocks`; ``config``: the whole study, None while a required block is invalid;
    ``robot``: the merged robot, or None)."""
    c, mc, u = blocks.get("controller"), blocks.get("montecarlo"), blocks.get("uncertainty")
    if c is not None:
        _timing_checks(c, blocks.get("trajectory"), issues)
    if mc is not None and mc.chunk_steps % mc.band_stride:
        issues.add(
            ("montecarlo", "chunk_steps"),
            f"chunk_steps = {mc.chunk_steps} must be a multiple of band_stride = "
            f"{mc.band_stride} (a band row every band_stride inner steps, within each chunk)",
        )
    pe = u.initial_pose_error if u is not None else None
    if pe is not None and pe.distribution != "none":
        spread = 1.0 if pe.distribution == "uniform" else 3.0
        if spread * pe.orientation > math.pi / 2:
            issues.add(
                ("uncertainty", "initial_pose_error", "orientation"),
                f"orientation spread {pe.orientation:g} rad per component: start poses turned "
                "by more than 90 degrees are not start errors; give a smaller value",
            )
    if robot is None:  # the cable counts below need the robot
        return
    m = len(robot.exit_points)
    if u is not None:
        if u.stiffness.kind == "fixed" and len(u.stiffness.values) != m:
            issues.add(
                ("uncertainty", "stiffness", "values"),
                f"{len(u.stiffness.values)} stiffnesses given for a robot of {m} cables",
            )
        for field in ("stiffness_assumed", "stiffness_nominal"):
            sa = getattr(u, field)
            if isinstance(sa, list) and len(sa) != m:
                issues.add(("uncertainty", field), f"{len(sa)} values for {m} cables")
    if c is not None and robot.tension_max is not None:
        _rating_check(c, robot, issues)
    # the memory estimate reads the whole study, its timing valid
    if (
        config is not None
        and mc is not None
        and c is not None
        and not any(i.path.startswith(("controller", "montecarlo")) for i in issues.items)
    ):
        _memory_check(config, m, issues)


def _rating_check(c, robot, issues: _Issues) -> None:
    """The controller's tension range within every cable's rated one (the robot's
    tension_min / tension_max): the tension distribution commands tensions in [tau_min,
    tau_max] and knows nothing of the ratings."""
    over = np.flatnonzero(c.tau_max > robot.tension_max)
    under = np.flatnonzero(c.tau_min < robot.tension_min)
    for name, field, bad, word, bound in (
        ("tau_max", "tension_max", over, "above", "at most"),
        ("tau_min", "tension_min", under, "below", "at least"),
    ):
        if not bad.size:
            continue
        rated = getattr(robot, field)
        k = int(bad[0])
        limit = rated[bad].min() if name == "tau_max" else rated[bad].max()
        file, line, _ = robot.where.get(field, (issues.file, None, "robot"))
        issues.add(
            ("controller", name),
            f"{name} = {getattr(c, name):g} N is {word} cable {k + 1}'s rated {field} = "
            f"{rated[k]:g} N ({file}:{line}): the tension distribution would command tensions "
            f"the cables are not rated for; set controller.{name} to {bound} {limit:g} N",
        )


def _timing_checks(c, trajectory, issues: _Issues) -> None:
    """dt1 a multiple of dt2, the duration (``controller.duration``, else the trajectory's;
    unknown while the trajectory is invalid) a multiple of dt1, tau_max above tau_min: each
    reported on its own. Then the checks of `cdpr_jax.ControllerSettings`, which need the
    duration and would repeat the first of these, only when all three pass."""
    ok = True
    if not _multiple(c.dt1, c.dt2):
        issues.add(("controller", "dt2"), f"dt2 = {c.dt2:g} s does not divide dt1 = {c.dt1:g} s")
        ok = False
    duration = c.duration
    if duration is None and trajectory is not None:
        duration = trajectory.duration
    if duration is None:
        ok = False
    elif not _multiple(duration, c.dt1):
        loc = ("controller", "duration") if c.duration is not None else ("trajectory",)
        issues.add(loc, f"duration {duration:g} s is not a multiple of dt1 = {c.dt1:g} s")
        ok = False
    if not c.tau_min < c.tau_max:
        issues.add(("controller", "tau_max"), f"tau_max must exceed tau_min = {c.tau_min:g} N")
        ok = False
    if ok:
        _settings_check(c, duration, issues)


def _settings_check(c, duration: float, issues: _Issues) -> None:
    """The checks of `cdpr_jax.ControllerSettings` itself (every group checks its options on
    construction), reported at the option the message names."""
    try:
        ControllerSettings.build(**{**c.options(), "duration": duration})
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        name, _, rest = msg.partition(": ")
        if name in OPTIONS:
            issues.add(("controller", name), rest)
        else:
            issues.add(("controller",), msg)


def _memory_check(config: StudyConfig, m: int, issues: _Issues) -> None:
    """Refuse a Monte-Carlo study whose memory estimate (from its config alone, see
    `experiments._estimate`) exceeds this machine's memory."""
    est = extrapolate(config, m, _cpu_devices(), None)
    if est.total_bytes > est.machine_bytes:
        issues.add(
            ("montecarlo", "samples"),
            f"the study needs about {gib(est.total_bytes)} of memory, more than this "
            f"machine's {gib(est.machine_bytes)} ({est.samples} samples; the band rows of a "
            f"chunk alone take {gib(est.memory['band_rows_of_a_chunk'])}: fewer samples, a "
            "smaller chunk_steps or a larger band_stride need less)",
        )


def _cpu_devices() -> int:
    """The devices a run will use: JAX's when it is already started, else one per core
    (what `cdpr-mc` asks XLA for)."""
    if "jax" in sys.modules:
        import jax  # only when a run has imported it already

        return len(jax.local_devices())
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def robot_of(config: StudyConfig):
    """Build the `cdpr_jax.Robot` (imports JAX)."""
    path = robot_file(config)
    overrides = config.robot.overrides()
    if path is None:
        return cdpr_jax.robot_from_dict(overrides, origin="robot")
    return cdpr_jax.load_robot(path, **overrides)


# The start of at most this many samples is checked by `validate` (the run checks them all).
VALIDATE_MAX_STARTS = 100_000


def _workspace_check(config: StudyConfig, issues: _Issues, robot_info=None) -> None:
    """The checks that need JAX: the cdpr_jax objects build, the trajectory stays in the
    static workspace (at 50 waypoints, then at every inner and high-level instant as the run
    computes them), the cables' wrench matrix has full rank at the start pose, and every
    start pose (the first pose of the trajectory moved by each sample's offset) has
    admissible tensions and a stable equilibrium of the rest lengths commanded there."""
    try:
        robot = robot_of(config)
    except ValueError as exc:
        issues.add(("robot",), str(exc))
        return
    try:
        traj = trajectory_of(config)
    except (ValueError, TypeError) as exc:
        issues.add(("trajectory",), str(exc))
        return
    try:
        b = build(config)
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        block = "controller" if msg.startswith(tuple(OPTIONS)) else "uncertainty"
        issues.add((block,), msg)
        return
    c = config.controller
    t = np.linspace(0.0, config.duration, WORKSPACE_WAYPOINTS)
    # the schedule's compiled tension program (deferred import: JAX)
    from cdpr_jax.control.schedule import tensions_along

    sol = tensions_along(robot, traj.position(t), traj.rotation(t), c.tau_min, c.tau_max)
    bad = ~sol.feasible
    if bad.any():
        i = int(np.argmax(bad))
        p = np.round(traj.position(t[i : i + 1])[0], 6).tolist()
        issues.add(
            ("trajectory",),
            f"leaves the static workspace: no admissible tensions in [{c.tau_min:g}, "
            f"{c.tau_max:g}] N at t = {t[i]:.6g} s, position {p} m "
            f"({int(bad.sum())} of {len(t)} sampled waypoints infeasible)",
        )
        return
    try:
        schedule = cdpr_jax.command_schedule(robot, traj, b.settings, b.stiffness_assumed)
    except cdpr_jax.WorkspaceError as exc:
        issues.add(("trajectory",), f"leaves the static workspace: {exc}")
        return
    if not _rest_length_check(config, robot, traj, schedule, issues, robot_info):
        return  # the start poses' equilibria of such rest lengths mean nothing
    _start_check(config, b, schedule, issues, robot_info)


def _rest_length_check(config: StudyConfig, robot, traj, schedule, issues, robot_info) -> bool:
    """Whether every rest length the run commands (`schedule`: at t = 0 and at each
    high-level target instant, l0 = rho - tau / K_assumed with the tensions tau the controller
    commands) is positive; else report the first instant and cable, at the field that sets
    K_assumed (a K_assumed below tau / rho asks for a cable shorter than nothing)."""
    l0 = np.concatenate([np.asarray(schedule.initial_l0)[None], np.asarray(schedule.l0c)])
    times = np.concatenate([[0.0], np.asarray(schedule.target_time)])
    bad = ~(l0 > 0)
    if not bad.any():
        return True
    i, j = (int(x) for x in np.argwhere(bad)[0])  # the rows are in time order
    pose = cdpr_jax.Pose(traj.position(times[i : i + 1])[0], traj.rotation(times[i : i + 1])[0])
    rho = float(np.asarray(cdpr_jax.inverse_kinematics(robot, pose))[j])
    k = float(np.asarray(schedule.stiffness_assumed)[j])
    tau = k * (rho - l0[i, j])  # the commanded tension: l0 = rho - tau / k
    if config.uncertainty.stiffness_assumed is not None:
        loc = ("uncertainty", "stiffness_assumed")
        where, note = (issues.file, issues.lines.line(loc), ".".join(loc)), ""
    else:
        where = (robot_info.where.get("stiffness") if robot_info else None) or (
            issues.file,
            issues.lines.line(("robot",)),
            "robot",
        )
        note = " (K_assumed: the robot's stiffness, unless uncertainty.stiffness_assumed)"
    p = np.round(np.asarray(pose.position), 6).tolist()
    issues.add_at(
        *where,
        f"non-positive commanded rest length: cable {j + 1} at t = {times[i]:.6g} s (position "
        f"{p} m) gets l0 = rho - tau / K_assumed = {rho:.6g} m - {tau:.6g} N / {k:.6g} N/m = "
        f"{l0[i, j]:.6g} m ({int(bad.any(axis=1).sum())} of {len(times)} commands have such a "
        f"rest length): K_assumed must exceed tau / rho = {tau / rho:.6g} N/m there{note}",
    )
    return False


def single_run_keys(seed: int):
    """The keys of a single run's draws (stiffness, measurement errors, start-pose offset):
    the first two split from key(seed), the offset's fold_in(key(seed), 2), so that a start
    error leaves the other draws those of the seed. A Monte-Carlo sample draws as
    `cdpr_jax.engine.montecarlo.sample_keys` says."""
    import jax

    key = jax.random.key(seed)
    key_k, key_e = jax.random.split(key)
    return key_k, key_e, jax.random.fold_in(key, 2)


def _start_offsets(config: StudyConfig, b):
    """The start-pose offsets (n, 6) the run will draw (the first VALIDATE_MAX_STARTS
    samples of a Monte-Carlo study, drawn as `run_montecarlo` draws them; none without a
    start error), and the number of samples of the study."""
    import jax  # deferred: JAX

    from cdpr_jax.engine.montecarlo import _params_for, sample_keys  # deferred: JAX

    model = b.pose_error_model
    if not model.active:
        return np.zeros((0, 6)), 0
    if config.montecarlo is None:
        key = single_run_keys(config.seed)[2]
        return np.asarray(cdpr_jax.initial_pose_offset(model, key))[None], 1
    n = config.montecarlo.samples
    keys = sample_keys(jax.random.key(config.montecarlo.seed), min(n, VALIDATE_MAX_STARTS))
    return np.asarray(_params_for(b.study(), keys, b.settings).initial_offset), n


_START_FN: dict[str, Any] = {}


def _start_fn():
    """Per start pose and its optimal tensions (`cdpr_jax.engine.montecarlo.start_tensions`):
    the smallest eigenvalue of the stiffness matrix of the commanded rest lengths, and the
    ratio of the smallest to the largest singular value of the wrench matrix."""
    fn = _START_FN.get("fn")
    if fn is None:
        import jax  # deferred: JAX
        import jax.numpy as jnp

        def one(rob, pose, tensions, k):
            l0 = cdpr_jax.rest_length_command(rob, pose, tensions, k)
            eig = jnp.linalg.eigvalsh(cdpr_jax.stiffness_matrix(rob, l0, k, pose))[0]
            sv = jnp.linalg.svd(cdpr_jax.wrench_matrix(rob, pose), compute_uv=False)
            return eig, sv[-1] / sv[0]

        fn = jax.jit(jax.vmap(one, in_axes=(None, 0, 0, None)))
        _START_FN["fn"] = fn
    return fn


def _start_check(config: StudyConfig, b, schedule, issues: _Issues, robot_info) -> None:
    from cdpr_jax.engine.montecarlo import start_tensions  # deferred: JAX

    offsets, n_samples = _start_offsets(config, b)
    k = len(offsets)
    # row 0: the trajectory's first pose itself; then the samples' start poses
    padded = 1 << max(0, k.bit_length())  # one compiled program per power of two
    offs = np.zeros((padded, 6))
    offs[1 : k + 1] = offsets
    k_assumed = b.robot.stiffness if b.stiffness_assumed is None else b.stiffness_assumed
    k_assumed = np.broadcast_to(np.asarray(k_assumed, float), (b.robot.n_cables,))
    c = config.controller
    poses, sol = start_tensions(b.robot, schedule, offs, float(c.tau_min), float(c.tau_max))
    eig, cond = _start_fn()(b.robot, poses, sol.tensions, k_assumed)
    feasible = sol.feasible
    feasible, eig, cond = (np.asarray(x)[: k + 1] for x in (feasible, eig, cond))
    p0 = np.round(np.asarray(schedule.desired_position[0]), 6).tolist()
    if not cond[0] >= 1e-10:
        where = (robot_info.where.get("platform_points") if robot_info else None) or (
            config.source,
            issues.lines.line(("robot",)),
            "robot",
        )
        issues.add_at(
            *where,
            "degenerate geometry: the cables' wrench matrix at the start pose "
            f"(position {p0} m) has rank < 6: the cables cannot hold the platform in "
            "every direction",
        )
        return
    if not eig[0] > 0:
        issues.add(
            ("trajectory",),
            f"the start pose (t = 0, position {p0} m) has no stable equilibrium of the "
            f"rest lengths commanded there: the smallest eigenvalue of the stiffness "
            f"matrix is {eig[0]:.3g} (<= 0)",
        )
        return
    if not b.pose_error_model.active:
        return
    feasible, eig, cond = feasible[1:], eig[1:], cond[1:]
    loc = ("uncertainty", "initial_pose_error", "position")
    checked = "" if k == n_samples else f" (the first {k} of {n_samples} checked)"
    out = ~feasible
    if out.any():
        i = int(np.argmax(out))
        issues.add(
            loc,
            f"{int(out.sum())} of {k} samples would start outside the static workspace (no "
            f"admissible tensions){checked}, e.g. sample {i} with offset (dp m, dtheta rad) "
            f"{np.round(offsets[i], 6).tolist()} from {p0} m; reduce the "
            "position/orientation spread",
        )
        return
    unstable = ~(eig > 0) | ~(cond >= 1e-10)
    if unstable.any():
        i = int(np.argmax(unstable))
        issues.add(
            loc,
            f"{int(unstable.sum())} of {k} samples would start where the rest lengths "
            f"commanded there have no stable equilibrium{checked}, e.g. sample {i} with "
            f"offset {np.round(offsets[i], 6).tolist()} from {p0} m; reduce the "
            "position/orientation spread",
        )


# ------------------------------------------------------------------ build


@dataclasses.dataclass(frozen=True)
class Built:
    """The cdpr_jax objects of a study (see `build`)."""

    robot: Any
    trajectory: Any
    settings: Any
    stiffness_model: Any
    error_model: Any
    thresholds: Any
    gains: tuple[float, float]
    stiffness_assumed: Any
    pose_error_model: Any = None
    stiffness_nominal: Any = None

    def study(self, settings=None):
        """The `cdpr_jax.Study` of these objects (`settings` replaces the ControllerSettings,
        for a probe over a shorter duration)."""
        return cdpr_jax.Study(
            self.robot,
            self.trajectory,
            self.settings if settings is None else settings,
            self.stiffness_model,
            self.error_model,
            gains=self.gains,
            thresholds=self.thresholds,
            stiffness_assumed=self.stiffness_assumed,
            initial_pose_error=self.pose_error_model,
            stiffness_nominal=self.stiffness_nominal,
        )

    @property
    def real_nominal(self):
        """(m,) N/m: the nominal of the real stiffness draws (stiffness_nominal, else the
        assumed stiffness, else the robot's)."""
        m = self.robot.n_cables
        for k in (self.stiffness_nominal, self.stiffness_assumed, self.robot.stiffness):
            if k is not None:
                return np.broadcast_to(np.asarray(k, float), (m,)).copy()


def trajectory_of(config: StudyConfig):
    params = config.trajectory.model_dump(exclude={"kind"}, exclude_none=True)
    return cdpr_jax.make_trajectory(config.trajectory.kind, **params)


def build(config: StudyConfig) -> Built:
    """The cdpr_jax objects of a validated study: robot, trajectory, ControllerSettings,
    StiffnessModel, MeasurementErrorModel, FlagThresholds, gains (Kp, kp), assumed stiffness
    (``None``: the robot's), InitialPoseErrorModel."""
    c = config.controller
    settings = ControllerSettings.build(**{**c.options(), "duration": config.duration})
    kp0, kv0 = cdpr_jax.default_gains(settings)
    gains = (
        float(kp0 if c.proportional_gain is None else c.proportional_gain),
        float(kv0 if c.velocity_gain is None else c.velocity_gain),
    )
    u = config.uncertainty
    s = u.stiffness
    # the parameters the config gives (each kind takes only its own)
    given = s.model_dump(exclude_unset=True, exclude={"kind"})
    if given.get("values") is not None:
        given["values"] = tuple(given["values"])
    stiffness_model = cdpr_jax.stiffness_model(s.kind, **given)
    e = u.measurement_error
    error_model = cdpr_jax.MeasurementErrorModel(**{**e.model_dump(), "unit": e.unit or "m"})
    pose_error_model = cdpr_jax.InitialPoseErrorModel(**u.initial_pose_error.model_dump())
    thresholds = cdpr_jax.FlagThresholds(**config.flags.model_dump())
    robot = robot_of(config)
    assumed = None
    if u.stiffness_assumed is not None:
        assumed = np.broadcast_to(np.asarray(u.stiffness_assumed, float), (robot.n_cables,))
    real_nominal = None
    if u.stiffness_nominal is not None:
        real_nominal = np.broadcast_to(np.asarray(u.stiffness_nominal, float), (robot.n_cables,))
    return Built(
        robot,
        trajectory_of(config),
        settings,
        stiffness_model,
        error_model,
        thresholds,
        gains,
        assumed,
        pose_error_model,
        real_nominal,
    )
