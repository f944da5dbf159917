"""The flagged-step record: the contract between the float simulator and `certify`.

See ``docs/flagged-step-record.md`` for the meaning of every field. This module depends on
NumPy only, so that the simulator can build records and `certify` can read them without JAX.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import numpy as np


class Flag(enum.IntFlag):
    """Why a period is flagged for rigorous re-verification (`StepRecord.flags` is a bit set
    of these; the simulator sets them, see ``docs/flagged-step-record.md``).

    CC_CHANGE: some cable changed configuration (taut <-> slack) in the period or at its
    start; NEAR_SLACK: a taut cable's tension or a slack cable's gap is under its threshold;
    NOT_CONVERGED: an FK solve of the period missed its tolerance; ILL_CONDITIONED: the
    stiffness matrix's condition estimate is over its threshold.
    """

    CC_CHANGE = 1
    NEAR_SLACK = 2
    NOT_CONVERGED = 4
    ILL_CONDITIONED = 8

    @property
    def kind(self) -> str:
        """The flag's name in reports and certification.json (``cc_change``, ...)."""
        return str(self.name).lower()


#: bit -> kind name, for every flag (the one list: `Flag`)
FLAG_NAMES = {int(f): f.kind for f in Flag}

_ARRAY_FIELDS = {
    "exit_points": (None, 3),
    "platform_points": (None, 3),
    "centre_of_mass": (3,),
    "stiffness": (None,),
    "position_start": (3,),
    "rotation_start": (3, 3),
    "taut_start": (None,),
    "l0_start": (None,),
    "velocity_start": (None,),
    "order": (None,),
    "time_constant": (None,),
    "position_end": (3,),
    "rotation_end": (3, 3),
    "taut_end": (None,),
}
#: Optional fields of a record whose period starts at a jump of the real rest lengths: the
#: float equilibrium just before the jump (all four or none; None in older records).
JUMP_FIELDS = {
    "l0_before": (None,),
    "position_before": (3,),
    "rotation_before": (3, 3),
    "taut_before": (None,),
}
_BOOL_FIELDS = {"taut_start", "taut_end", "taut_before"}
#: The fields that define the model of the period (everything but the float end result).
MODEL_FIELDS = (
    "t0",
    "dt",
    "exit_points",
    "platform_points",
    "mass",
    "centre_of_mass",
    "gravity",
    "stiffness",
    "position_start",
    "rotation_start",
    "l0_start",
    "velocity_start",
    "order",
    "time_constant",
)


@dataclasses.dataclass(frozen=True)
class StepRecord:
    """One inner period of one sample, replayable without JAX (SI units throughout)."""

    sample_id: int
    step_index: int
    t0: float
    dt: float
    exit_points: np.ndarray
    platform_points: np.ndarray
    mass: float
    centre_of_mass: np.ndarray
    gravity: float
    stiffness: np.ndarray
    position_start: np.ndarray
    rotation_start: np.ndarray
    taut_start: np.ndarray
    l0_start: np.ndarray
    velocity_start: np.ndarray
    order: np.ndarray
    time_constant: np.ndarray
    position_end: np.ndarray
    rotation_end: np.ndarray
    taut_end: np.ndarray
    flags: int = 0
    l0_before: np.ndarray | None = None
    position_before: np.ndarray | None = None
    rotation_before: np.ndarray | None = None
    taut_before: np.ndarray | None = None

    def __post_init__(self) -> None:
        m = None
        given = [name for name in JUMP_FIELDS if getattr(self, name) is not None]
        if given and len(given) != len(JUMP_FIELDS):
            missing = sorted(set(JUMP_FIELDS) - set(given))
            raise ValueError(
                f"StepRecord: the jump fields come together; {given} given, {missing} missing"
            )
        shapes = dict(_ARRAY_FIELDS)
        if given:
            shapes.update(JUMP_FIELDS)
        for name, shape in shapes.items():
            dtype = bool if name in _BOOL_FIELDS else np.float64
            value = np.array(getattr(self, name), dtype=dtype)
            if value.ndim != len(shape):
                raise ValueError(
                    f"StepRecord.{name}: expected {len(shape)} dims, got {value.shape}"
                )
            for got, want in zip(value.shape, shape, strict=True):
                if want is None:
                    if m is None:
                        m = got
                    elif got != m:
                        raise ValueError(
                            f"StepRecord.{name}: {got} cables where other fields have {m}"
                        )
                elif got != want:
                    raise ValueError(
                        f"StepRecord.{name}: expected shape {shape}, got {value.shape}"
                    )
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        for name in ("t0", "dt", "mass", "gravity"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("sample_id", "step_index", "flags"):
            object.__setattr__(self, name, int(getattr(self, name)))
        if not self.dt > 0:
            raise ValueError(f"StepRecord.dt must be positive, got {self.dt}")
        if not self.mass > 0:
            raise ValueError(f"StepRecord.mass must be positive, got {self.mass}")

    @property
    def n_cables(self) -> int:
        return int(self.stiffness.shape[0])

    @property
    def has_jump(self) -> bool:
        """The period starts at a jump of the real rest lengths (the jump fields are given)."""
        return self.l0_before is not None

    def invalid_inputs(self) -> list[str]:
        """Names of the model fields (and jump fields) that cannot define a model: non-finite
        entries, or a time constant that is not positive. Empty for a usable record."""
        names = list(MODEL_FIELDS) + (
            ["l0_before", "position_before", "rotation_before"] if self.has_jump else []
        )
        bad = [n for n in names if not np.all(np.isfinite(getattr(self, n)))]
        if "time_constant" not in bad and not np.all(self.time_constant > 0):
            bad.append("time_constant (not > 0)")
        return bad

    def non_finite_end(self) -> list[str]:
        """Names of the float end-result fields with a non-finite entry."""
        return [
            n for n in ("position_end", "rotation_end") if not np.all(np.isfinite(getattr(self, n)))
        ]

    def l0_at(self, s: float | np.ndarray) -> np.ndarray:
        """Rest lengths (m,) at time t0 + s by the closed-form actuator model (float64)."""
        u = self.time_constant
        return (
            self.l0_start
            + self.order * s
            + (self.velocity_start - self.order) * u * (1.0 - np.exp(-s / u))
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain Python types (lists, floats, bools): JSON-serialisable."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is None and f.name in JUMP_FIELDS:
                continue  # absent: records without a jump keep the old form
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StepRecord:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"StepRecord: unknown fields {sorted(unknown)}")
        kept = {k: data[k] for k in names if k in data}
        for k in JUMP_FIELDS:
            if kept.get(k, 0) is None:  # written as null: absent
                del kept[k]
        return cls(**kept)
