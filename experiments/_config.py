"""Study YAML files -> validated `StudyConfig` -> cdpr_jax objects.

`load_config` reads a file with ``yaml.safe_load``, validates every top-level block, runs the
physical checks and (optionally) the workspace check, and raises one `ConfigError` listing
every problem as ``file:line: field.path: message``. Line numbers come from the composed YAML
node tree (``yaml.compose``). Nothing is run or written for an invalid file.

JAX is imported only by the workspace check and by `build`.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import yaml
from pydantic import TypeAdapter, ValidationError

from ._schema import REQUIRED, SECTIONS, StudyConfig

__all__ = ["ConfigError", "ConfigIssue", "Built", "load_config", "validate_data", "build"]

ROBOTS_DIR = Path(__file__).resolve().parents[1] / "configs" / "robots"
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
    """Every problem of one study file, reported at once (``.issues``)."""

    def __init__(self, issues: list[ConfigIssue]):
        self.issues = list(issues)
        head = f"{len(self.issues)} error(s) in {self.issues[0].file}" if issues else "invalid"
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


def _parse(text: str, file: str) -> tuple[Any, LineMap]:
    try:
        data = yaml.safe_load(text)
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        line = mark.line + 1 if mark is not None else None
        raise ConfigError([ConfigIssue(file, line, "", f"malformed YAML: {problem}")]) from None
    return data, LineMap(root)


# ------------------------------------------------------------------ validation


class _Issues:
    def __init__(self, file: str, lines: LineMap):
        self.file, self.lines, self.items = file, lines, []

    def add(self, loc: tuple[Any, ...], message: str, line_loc: tuple[Any, ...] | None = None):
        path = ".".join(str(p) for p in loc if not _is_union_tag(p))
        issue = ConfigIssue(self.file, self.lines.line(line_loc or loc), path, message)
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
    inp = err.get("input")
    if err["type"] not in ("value_error",) and not isinstance(inp, dict | list):
        msg += f" (got {inp!r})"
    return msg


def validate_data(
    data: Any, file: str, lines: LineMap | None = None, *, workspace: bool = True
) -> StudyConfig:
    """Validate a parsed study mapping; raise `ConfigError` with every problem found."""
    lines = lines or LineMap(None)
    issues = _Issues(file, lines)
    if not isinstance(data, dict):
        issues.add((), f"a study file must be a mapping of blocks, got {type(data).__name__}")
        raise ConfigError(issues.items)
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
            for err in exc.errors():
                issues.add((name, *err["loc"]), _pydantic_message(err))
    for key in ("name", "description"):
        if data.get(key) is not None and not isinstance(data[key], str):
            issues.add((key,), f"must be a string, got {data[key]!r}")
    seed = data.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool):
        issues.add(("seed",), f"must be an integer, got {seed!r}")
    if any(k not in sections for k in REQUIRED):
        raise ConfigError(issues.items)
    invalid = {k for k in SECTIONS if k in data and k not in sections}
    config = StudyConfig(
        **sections,
        name=data.get("name"),
        description=data.get("description"),
        seed=seed,
        source=file,
    )
    _physical_checks(config, issues, invalid)
    if not issues.items and workspace:
        _workspace_check(config, issues)
    if not issues.items and config.tune is not None:
        from ._tune import check_tune

        check_tune(config, issues, workspace=workspace)
    if not issues.items and config.sweep is not None:
        from ._sweep import check_sweep

        check_sweep(config, data, issues, workspace=workspace)
    if issues.items:
        raise ConfigError(issues.items)
    return config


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
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError([ConfigIssue(file, None, "", f"cannot read: {exc.strerror}")]) from None
    data, lines = _parse(text, file)
    return validate_data(data, file, lines, workspace=workspace)


def _multiple(a: float, b: float) -> bool:
    r = a / b
    return round(r) >= 1 and abs(r - round(r)) <= 1e-9 * max(r, 1.0)


def _physical_checks(config: StudyConfig, issues: _Issues, invalid: set[str]) -> None:
    c = config.controller
    if "controller" in invalid:
        pass
    elif not _multiple(c.dt1, c.dt2):
        issues.add(("controller", "dt2"), f"dt2 = {c.dt2:g} s does not divide dt1 = {c.dt1:g} s")
    elif not _multiple(config.duration, c.dt1):
        loc = ("controller", "duration") if c.duration is not None else ("trajectory",)
        issues.add(loc, f"duration {config.duration:g} s is not a multiple of dt1 = {c.dt1:g} s")
    elif not c.tau_min < c.tau_max:
        issues.add(("controller", "tau_max"), f"tau_max must exceed tau_min = {c.tau_min:g} N")
    try:
        m = _cable_count(config)
    except ValueError as exc:
        issues.add(("robot",), str(exc))
        return
    u = config.uncertainty
    if "uncertainty" in invalid:
        return
    if u.stiffness.kind == "fixed" and len(u.stiffness.values) != m:
        issues.add(
            ("uncertainty", "stiffness", "values"),
            f"{len(u.stiffness.values)} stiffnesses given for a robot of {m} cables",
        )
    sa = u.stiffness_assumed
    if isinstance(sa, list) and len(sa) != m:
        issues.add(("uncertainty", "stiffness_assumed"), f"{len(sa)} values for {m} cables")


def robot_file(config: StudyConfig) -> Path | None:
    """The robot file: a path (relative to the study file) or a name under configs/robots/."""
    name = config.robot.file
    if name is None:
        return None
    base = Path(config.source).parent if config.source else Path.cwd()
    candidates = [base / name, Path(name), ROBOTS_DIR / name, ROBOTS_DIR / f"{name}.yaml"]
    for p in candidates:
        if p.is_file():
            return p.resolve()
    raise ValueError(f"robot file {name!r} not found (looked in {base} and {ROBOTS_DIR})")


def _cable_count(config: StudyConfig) -> int:
    """Number of cables, read without JAX (the robot itself is checked by `robot_of`)."""
    points = config.robot.exit_points
    path = robot_file(config)
    if points is None and path is not None:
        try:
            data = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise ValueError(f"robot file {path}: cannot read ({exc})") from None
        points = data.get("exit_points") if isinstance(data, dict) else None
    if not isinstance(points, list) or not points:
        raise ValueError(f"robot file {path}: no exit_points list")
    return len(points)


def robot_of(config: StudyConfig):
    """Build the `cdpr_jax.Robot` (imports cdpr_jax)."""
    import cdpr_jax

    path = robot_file(config)
    overrides = config.robot.overrides()
    if path is None:
        return cdpr_jax.robot_from_dict(overrides, origin="robot")
    return cdpr_jax.load_robot(path, **overrides)


def _workspace_check(config: StudyConfig, issues: _Issues) -> None:
    import jax
    import numpy as np

    import cdpr_jax

    try:
        robot = robot_of(config)
        traj = trajectory_of(config)
    except ValueError as exc:
        issues.add(
            ("robot",) if isinstance(exc, cdpr_jax.RobotFileError) else ("trajectory",), str(exc)
        )
        return
    c = config.controller
    t = np.linspace(0.0, config.duration, WORKSPACE_WAYPOINTS)
    sol = _feasibility(
        robot, traj.position(t), traj.rotation(t), c.tau_min, c.tau_max, jax, cdpr_jax
    )
    bad = ~np.asarray(sol)
    if bad.any():
        i = int(np.argmax(bad))
        p = np.round(traj.position(t[i : i + 1])[0], 6).tolist()
        issues.add(
            ("trajectory",),
            f"leaves the static workspace: no admissible tensions in [{c.tau_min:g}, "
            f"{c.tau_max:g}] N at t = {t[i]:.6g} s, position {p} m "
            f"({int(bad.sum())} of {len(t)} sampled waypoints infeasible)",
        )


_FEASIBLE_FN: dict[str, Any] = {}


def _feasibility(robot, positions, rotations, tau_min, tau_max, jax, cdpr_jax):
    fn = _FEASIBLE_FN.get("fn")
    if fn is None:

        def one(rob, p, r, lo, hi):
            return cdpr_jax.optimal_tensions(rob, cdpr_jax.Pose(p, r), lo, hi).feasible

        fn = jax.jit(jax.vmap(one, in_axes=(None, 0, 0, None, None)))
        _FEASIBLE_FN["fn"] = fn
    import jax.numpy as jnp

    return fn(robot, jnp.asarray(positions), jnp.asarray(rotations), tau_min, tau_max)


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


def trajectory_of(config: StudyConfig):
    import cdpr_jax

    params = config.trajectory.model_dump(exclude={"kind"}, exclude_none=True)
    return cdpr_jax.make_trajectory(config.trajectory.kind, **params)


def build(config: StudyConfig) -> Built:
    """The cdpr_jax objects of a validated study: robot, trajectory, ControllerSettings,
    StiffnessModel, MeasurementErrorModel, FlagThresholds, gains (Kp, kp), assumed stiffness
    (``None``: the robot's), InitialPoseErrorModel."""
    import numpy as np

    import cdpr_jax

    c = config.controller
    settings = cdpr_jax.ControllerSettings(
        dt1=c.dt1,
        dt2=c.dt2,
        duration=config.duration,
        look_ahead=c.look_ahead,
        law=c.law,
        measure_every=c.measure_every,
        target=c.target,
        time_constant=c.time_constant,
        velocity_limit=c.velocity_limit,
        tau_min=c.tau_min,
        tau_max=c.tau_max,
        substeps=c.substeps,
        newton_iterations=c.newton_iterations,
        newton_extra_iterations=c.newton_extra_iterations,
        newton_tol=c.newton_tol,
        locate_events=c.locate_events,
        branch_radius=c.branch_radius,
    )
    kp0, kv0 = cdpr_jax.default_gains(settings)
    gains = (
        float(kp0 if c.proportional_gain is None else c.proportional_gain),
        float(kv0 if c.velocity_gain is None else c.velocity_gain),
    )
    u = config.uncertainty
    s = u.stiffness
    stiffness_model = cdpr_jax.StiffnessModel(
        s.kind,
        values=None if s.values is None else tuple(s.values),
        fraction=s.fraction,
        sigma_log=s.sigma_log,
    )
    e = u.measurement_error
    error_model = cdpr_jax.MeasurementErrorModel(
        e.distribution,
        low=e.low,
        high=e.high,
        mean=e.mean,
        std=e.std,
        unit=e.unit or "m",
        mode=e.mode,
        location=e.location,
    )
    pe = u.initial_pose_error
    pose_error_model = cdpr_jax.InitialPoseErrorModel(pe.distribution, pe.position, pe.orientation)
    f = config.flags
    thresholds = cdpr_jax.FlagThresholds(f.near_slack_tension, f.near_slack_gap, f.condition)
    robot = robot_of(config)
    assumed = None
    if u.stiffness_assumed is not None:
        assumed = np.broadcast_to(np.asarray(u.stiffness_assumed, float), (robot.n_cables,))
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
    )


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
