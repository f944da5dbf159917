"""The shipped robots and study configs, found by name; and the robot file a study config
names (`robot_file`: a path, else a shipped robot).

The repository keeps them in ``configs/`` (study configs) and ``configs/robots/`` (robots).
The built distribution carries the same files as the package data ``experiments/configs``
(pyproject.toml and setup.py map the package ``experiments.configs`` onto ``configs/``), so
a non-editable install (a wheel, ``pip install .``) finds them through
`importlib.resources`. A source checkout or an editable install has no such folder inside the
package: there the ``configs/`` folder of the source tree that this package was imported from
is used (an editable install points at that tree; never at another clone's files).

A name is a file name under the folder, with or without ``.yaml``.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ._schema import StudyConfig

__all__ = [
    "shipped_root",
    "robot_file",
    "robot_path",
    "config_path",
    "shipped_robots",
    "shipped_configs",
]

ROBOTS = "robots"
SUFFIX = ".yaml"


def shipped_root() -> Path:
    """The folder of the shipped files: ``configs/`` inside the installed package, else the
    ``configs/`` folder of the source tree beside it."""
    inside = importlib.resources.files("experiments") / "configs"
    if inside.is_dir():
        if not isinstance(inside, Path):
            # pip unpacks wheels onto the file system; a zipped package is not supported
            raise RuntimeError(f"the shipped configs {inside} are not files on disk")
        return inside
    source = Path(__file__).resolve().parents[1] / "configs"
    if (source / ROBOTS).is_dir():
        return source
    raise FileNotFoundError(
        f"no shipped configs: neither {inside} (an installed package) nor {source} (a source "
        "checkout) exists"
    )


def _names(folder: Path) -> list[str]:
    return sorted(p.stem for p in folder.glob(f"*{SUFFIX}") if p.is_file())


def shipped_robots() -> list[str]:
    """The names of the shipped robots (``robot: NAME`` in a study config)."""
    return _names(shipped_root() / ROBOTS)


def shipped_configs() -> list[str]:
    """The names of the shipped study configs (``cdpr-mc run NAME``)."""
    return _names(shipped_root())


def _lookup(folder: Path, name: str, kind: str) -> Path:
    """The file of shipped name ``name`` (``cogiro_paper`` or ``cogiro_paper.yaml``) in
    ``folder``; FileNotFoundError listing the shipped names if none (a name with a folder
    part is no shipped name)."""
    stem = name[: -len(SUFFIX)] if name.endswith(SUFFIX) else name
    path = folder / f"{stem}{SUFFIX}"
    if stem and Path(name).name == name and path.is_file():
        return path
    raise FileNotFoundError(f"no shipped {kind} {name!r} (shipped: {', '.join(_names(folder))})")


def robot_path(name: str) -> Path:
    """The shipped robot file of that name; FileNotFoundError listing the shipped robots."""
    return _lookup(shipped_root() / ROBOTS, name, "robot")


def config_path(name: str) -> Path:
    """The shipped study config of that name; FileNotFoundError listing the shipped configs."""
    return _lookup(shipped_root(), name, "config")


def robot_file(config: StudyConfig) -> Path | None:
    """The robot file of a study config: a path (relative to the study file, else to the
    working folder), else the name of a shipped robot (`robot_path`); None for a robot given
    inline."""
    name = config.robot.file
    if name is None:
        return None
    base = Path(config.source).parent if config.source else Path.cwd()
    for p in (base / name, Path(name)):
        if p.is_file():
            return p.resolve()
    try:
        return robot_path(name)
    except FileNotFoundError as exc:
        looked = ", ".join(dict.fromkeys(str(p) for p in (base / name, Path(name).resolve())))
        raise ValueError(f"robot file {name!r} not found: no file {looked}; {exc}") from None
