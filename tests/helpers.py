"""Shared test helpers: reference data, random robots, jitted entry points."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

import cdpr_jax as cj

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = ROOT / "configs" / "robots"
# published FK reference cases, carried with the tests (nothing outside the repository is read)
REFERENCE = Path(__file__).resolve().parent / "data" / "fk_cases.json"

solve = jax.jit(cj.solve_equilibrium)
optimal = jax.jit(cj.optimal_tensions)


def reference_cases() -> list[dict]:
    return json.loads(REFERENCE.read_text())["cases"]


def robot_of_case(case: dict) -> cj.Robot:
    return cj.Robot(
        case["A"],
        case["b"],
        case["mass"],
        case["K"],
        case["com_platform"],
        case["g"],
        name=case["name"],
    )


def random_suspended_robot(rng: np.random.Generator) -> cj.Robot:
    """A random 8-cable suspended robot of CoGiRo's layout: every exit point moved by up to
    +-1.5 m, every platform point by up to +-0.15 m, random mass, stiffness, centre of mass."""
    base = cj.load_robot(ROBOTS / "cogiro.yaml")
    a = np.asarray(base.exit_points) + rng.uniform(-1.5, 1.5, (8, 3))
    b = np.asarray(base.platform_points) + rng.uniform(-0.15, 0.15, (8, 3))
    return cj.Robot(
        a,
        b,
        mass=rng.uniform(1.0, 20.0),
        stiffness=rng.uniform(1e3, 1e4, 8),
        centre_of_mass=rng.uniform(-0.05, 0.05, 3) + [0.0, 0.0, 0.3],
    )
