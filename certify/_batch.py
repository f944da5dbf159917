"""Columnar batches of flagged steps and their certification: `RecordBatch`, `certify_batch`.

A `RecordBatch` holds the robot once and every per-record field of `StepRecord` as one array
with a leading record axis (docs/certify.md, "Batches"). `certify_batch` runs the fast pass
(`_fast`) on chunks of it and the ball-arithmetic `verify_step` on what the fast pass leaves,
in worker processes (joblib loky) when n_jobs > 1, and returns a `BatchResult` of arrays.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from ._budget import DEFAULT_TIME_BUDGET
from ._fast import UNDECIDED_CODE, fast_pass
from ._record import FLAG_NAMES, JUMP_FIELDS, MODEL_FIELDS, StepRecord

STATUS_NAMES = ("certified", "refuted", "undecided")  # index = status code
METHOD_NAMES = ("fast", "arb", "input")  # which pass decided: fast interval, arb, input check
FAST, ARB, INPUT = 0, 1, 2
# Records per certification task (a worker's chunk) by default. The fast pass works on a whole
# chunk at once; its loops go on until the chunk's slowest record is done, at a cost per round
# that hardly depends on how many records are left, and the few records its first run leaves
# are run again as a small batch of their own, so a larger chunk spreads those costs over more
# records. On the main job's flagged steps (one process, CPU time): 0.81-0.89 ms per step with
# chunks of 4096 records against 1.17-1.47 ms with 1024; a worker's peak memory about 290 MB
# against 110 MB (docs/certify.md, "Speed of the fast pass"). Results do not depend on it.
CHUNK_SIZE = 4096

_ROBOT = ("exit_points", "platform_points", "mass", "centre_of_mass", "gravity")
# per-record fields: trailing shape (None = cables), dtype
_PER_RECORD = {
    "sample_id": ((), np.int64),
    "step_index": ((), np.int64),
    "t0": ((), np.float64),
    "dt": ((), np.float64),
    "flags": ((), np.int64),
    "stiffness": ((None,), np.float64),
    "position_start": ((3,), np.float64),
    "rotation_start": ((3, 3), np.float64),
    "taut_start": ((None,), bool),
    "l0_start": ((None,), np.float64),
    "velocity_start": ((None,), np.float64),
    "order": ((None,), np.float64),
    "time_constant": ((None,), np.float64),
    "position_end": ((3,), np.float64),
    "rotation_end": ((3, 3), np.float64),
    "taut_end": ((None,), bool),
    "has_jump": ((), bool),
    "l0_before": ((None,), np.float64),
    "position_before": ((3,), np.float64),
    "rotation_before": ((3, 3), np.float64),
    "taut_before": ((None,), bool),
}


@dataclasses.dataclass(frozen=True)
class RecordBatch:
    """Flagged steps of one robot in columns (SI units; n records, m cables).

    Robot (once): exit_points (m, 3) m, platform_points (m, 3) m, mass kg, centre_of_mass
    (3,) m, gravity m/s^2. Per record (leading axis n): the `StepRecord` fields (sample_id,
    step_index, t0, dt, flags, stiffness, position/rotation/taut/l0_start, velocity_start,
    order, time_constant, position/rotation/taut_end), has_jump (n,) bool and the jump
    fields l0_before (n, m), position_before (n, 3), rotation_before (n, 3, 3), taut_before
    (n, m) (NaN / False in rows without a jump). `from_records` builds one from StepRecords;
    any other builder (the engine's chunks) gives the arrays directly.
    """

    exit_points: np.ndarray
    platform_points: np.ndarray
    mass: float
    centre_of_mass: np.ndarray
    gravity: float
    sample_id: np.ndarray
    step_index: np.ndarray
    t0: np.ndarray
    dt: np.ndarray
    flags: np.ndarray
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
    has_jump: np.ndarray | None = None
    l0_before: np.ndarray | None = None
    position_before: np.ndarray | None = None
    rotation_before: np.ndarray | None = None
    taut_before: np.ndarray | None = None

    def __post_init__(self) -> None:
        a = np.array(self.exit_points, dtype=float)
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"RecordBatch.exit_points: expected (m, 3), got {a.shape}")
        m = a.shape[0]
        b = np.array(self.platform_points, dtype=float)
        if b.shape != (m, 3):
            raise ValueError(f"RecordBatch.platform_points: expected ({m}, 3), got {b.shape}")
        com = np.array(self.centre_of_mass, dtype=float)
        if com.shape != (3,):
            raise ValueError(f"RecordBatch.centre_of_mass: expected (3,), got {com.shape}")
        for name, v in (("exit_points", a), ("platform_points", b), ("centre_of_mass", com)):
            v.setflags(write=False)
            object.__setattr__(self, name, v)
        object.__setattr__(self, "mass", float(self.mass))
        object.__setattr__(self, "gravity", float(self.gravity))
        n = np.shape(self.sample_id)[0] if np.ndim(self.sample_id) else None
        if n is None:
            raise ValueError("RecordBatch.sample_id: expected a (n,) array")
        if self.has_jump is None:
            object.__setattr__(self, "has_jump", np.zeros(n, dtype=bool))
            fill = {
                "l0_before": np.full((n, m), np.nan),
                "position_before": np.full((n, 3), np.nan),
                "rotation_before": np.full((n, 3, 3), np.nan),
                "taut_before": np.zeros((n, m), dtype=bool),
            }
            for k, v in fill.items():
                if getattr(self, k) is not None:
                    raise ValueError(f"RecordBatch.{k}: given without has_jump")
                object.__setattr__(self, k, v)
        for name, (trail, dtype) in _PER_RECORD.items():
            raw = getattr(self, name)
            if raw is None:
                raise ValueError(f"RecordBatch.{name}: missing (has_jump given without it)")
            v = np.array(raw, dtype=dtype)
            want = (n,) + tuple(m if t is None else t for t in trail)
            if v.shape != want:
                raise ValueError(f"RecordBatch.{name}: expected shape {want}, got {v.shape}")
            v.setflags(write=False)
            object.__setattr__(self, name, v)

    # -- structure -----------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.sample_id.shape[0])

    @property
    def n_cables(self) -> int:
        return int(self.exit_points.shape[0])

    def take(self, idx) -> RecordBatch:
        """The records idx (indices or a boolean mask), robot shared."""
        kw = {k: getattr(self, k) for k in _ROBOT}
        kw.update({k: getattr(self, k)[idx] for k in _PER_RECORD})
        return RecordBatch(**kw)

    def chunks(self, size: int, balanced: bool = False) -> Iterator[RecordBatch]:
        """Consecutive batches of at most `size` records: all of `size` but the last, or
        (balanced) as few as that and of sizes that differ by at most one (a small last
        chunk costs more per record in the fast pass: `CHUNK_SIZE`)."""
        if size < 1:
            raise ValueError(f"chunk size: must be >= 1, got {size}")
        n = len(self)
        k = -(-n // size)
        if balanced and k:
            bounds = [i * n // k for i in range(k + 1)]
        else:
            bounds = [*range(0, n, size), n]
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
            yield self.take(slice(lo, hi))

    def tasks(self, size: int, workers: int) -> list[RecordBatch]:
        """The chunks handed to `workers` workers: at most `size` records each, at least one
        per worker when there are records enough, of equal sizes (`chunks(..., balanced)`)."""
        size = min(size, max(1, -(-len(self) // max(1, workers))))
        return list(self.chunks(size, balanced=True))

    @staticmethod
    def concat(batches: Sequence[RecordBatch]) -> RecordBatch:
        """One batch from several of the same robot."""
        if not batches:
            raise ValueError("RecordBatch.concat: no batch")
        first = batches[0]
        for other in batches[1:]:
            _same_robot(first, other, "RecordBatch.concat")
        kw = {k: getattr(first, k) for k in _ROBOT}
        kw.update({k: np.concatenate([getattr(b, k) for b in batches]) for k in _PER_RECORD})
        return RecordBatch(**kw)

    # -- records -------------------------------------------------------------------------
    @classmethod
    def from_records(cls, records: Sequence[StepRecord]) -> RecordBatch:
        """Columns of StepRecords that share one robot (exit/platform points, mass, centre of
        mass, gravity; ValueError naming the field and record otherwise)."""
        if not records:
            raise ValueError("RecordBatch.from_records: no record")
        r0 = records[0]
        for i, r in enumerate(records[1:], start=1):
            for k in _ROBOT:
                if not np.array_equal(getattr(r, k), getattr(r0, k)):
                    raise ValueError(
                        f"RecordBatch.from_records: record {i} (sample {r.sample_id}, step "
                        f"{r.step_index}) has another {k} than record 0: one robot per batch"
                    )
        kw = {k: getattr(r0, k) for k in _ROBOT}
        n, m = len(records), r0.n_cables
        for name in _PER_RECORD:
            if name == "has_jump":
                kw[name] = np.array([r.has_jump for r in records])
            elif name in JUMP_FIELDS:
                shape = {"position_before": (3,), "rotation_before": (3, 3)}.get(name, (m,))
                empty = np.zeros(shape, bool) if name == "taut_before" else np.full(shape, np.nan)
                kw[name] = np.stack(
                    [empty if getattr(r, name) is None else getattr(r, name) for r in records]
                )
            else:
                kw[name] = np.stack([np.asarray(getattr(r, name)) for r in records])
        del n
        return cls(**kw)

    def record(self, i: int) -> StepRecord:
        """Record i as a StepRecord (the ball-arithmetic path's input)."""
        kw = {k: getattr(self, k) for k in _ROBOT}
        for name in _PER_RECORD:
            if name == "has_jump" or (name in JUMP_FIELDS and not self.has_jump[i]):
                continue
            kw[name] = getattr(self, name)[i]
        return StepRecord(**kw)

    def invalid_inputs(self) -> list[list[str]]:
        """Per record, the model fields that cannot define a model (as
        `StepRecord.invalid_inputs`): non-finite entries, non-positive time constants."""
        bad: list[list[str]] = [[] for _ in range(len(self))]
        robot_bad = [k for k in _ROBOT if not np.all(np.isfinite(getattr(self, k)))]
        names = [k for k in MODEL_FIELDS if k not in _ROBOT]
        jump = ["l0_before", "position_before", "rotation_before"]
        for name in names + jump:
            v = getattr(self, name)
            fin = np.all(np.isfinite(v.reshape(len(self), -1)), axis=1)
            if name in jump:
                fin |= ~self.has_jump
            for i in np.flatnonzero(~fin):
                bad[i].append(name)
        pos = np.all(self.time_constant > 0, axis=1)
        for i in np.flatnonzero(~pos):
            if "time_constant" not in bad[i]:
                bad[i].append("time_constant (not > 0)")
        if robot_bad:
            for b in bad:
                b[:0] = robot_bad
        return bad

    # -- files ---------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """A compressed .npz of every field (robot and columns)."""
        arrays = {k: np.asarray(getattr(self, k)) for k in _ROBOT + tuple(_PER_RECORD)}
        np.savez_compressed(path, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> RecordBatch:
        with np.load(path) as data:
            missing = [k for k in _ROBOT + tuple(_PER_RECORD) if k not in data]
            if missing:
                raise ValueError(f"{path}: not a RecordBatch file (missing {missing})")
            kw = {k: data[k] for k in _ROBOT + tuple(_PER_RECORD)}
        kw["mass"], kw["gravity"] = float(kw["mass"]), float(kw["gravity"])
        return cls(**kw)


def _same_robot(a: RecordBatch, b: RecordBatch, where: str) -> None:
    for k in _ROBOT:
        if not np.array_equal(getattr(a, k), getattr(b, k)):
            raise ValueError(f"{where}: batches of different robots ({k} differs)")


@dataclasses.dataclass(frozen=True)
class BatchResult:
    """Per-record outcome of `certify_batch` (arrays with a leading record axis, input order).

    status (n,) int8: index into STATUS_NAMES (0 certified, 1 refuted, 2 undecided);
    method (n,) int8: index into METHOD_NAMES (0 the fast pass, 1 `verify_step`, 2 the input
    check); reason (n,) str ("" when certified); sample_id, step_index, flags (n,);
    pose_lower / pose_upper (n, 6), rotation_lower / rotation_upper (n, 3, 3), taut_end
    (n, m): the enclosure at t0 + dt and the proven configuration (NaN / False where none);
    gap, position_gap, rotation_gap, start_gap, jump_gap (n,) as in `Certificate`;
    events, jump_events (n,) tuples of `Event` (period events in absolute time; jump events
    in lam);
    jump_proof (n,) str: how the jump before the period was followed, "events" (its
    configuration changes located, in jump_events), "monotonicity" (proven without locating
    them, docs/certify.md; jump_events empty) or "" (no jump, or nothing proven);
    fast_reason (n,): why the fast pass handed a record on ("" where it decided);
    time_s (n,): seconds per record (the fast pass's share of its chunk, plus verify_step's).
    """

    status: np.ndarray
    method: np.ndarray
    reason: np.ndarray
    sample_id: np.ndarray
    step_index: np.ndarray
    flags: np.ndarray
    pose_lower: np.ndarray
    pose_upper: np.ndarray
    rotation_lower: np.ndarray
    rotation_upper: np.ndarray
    taut_end: np.ndarray
    gap: np.ndarray
    position_gap: np.ndarray
    rotation_gap: np.ndarray
    start_gap: np.ndarray
    jump_gap: np.ndarray
    events: np.ndarray
    jump_events: np.ndarray
    jump_proof: np.ndarray
    fast_reason: np.ndarray
    time_s: np.ndarray

    def __len__(self) -> int:
        return int(self.status.shape[0])

    def status_names(self) -> np.ndarray:
        return np.array(STATUS_NAMES, dtype=object)[self.status]

    def counts(self) -> dict[str, int]:
        """{certified, refuted, undecided}: number of records."""
        c = np.bincount(self.status, minlength=3)
        return {name: int(c[i]) for i, name in enumerate(STATUS_NAMES)}

    def counts_by_method(self) -> dict[str, dict[str, int]]:
        """{fast, arb, input}: counts per status among the records that pass decided."""
        return {
            name: _count(self.status[self.method == code]) for code, name in enumerate(METHOD_NAMES)
        }

    def counts_by_flag(self) -> dict[str, dict[str, int]]:
        """Per flag kind (FLAG_NAMES; a record counts under every bit it carries, "none" for
        records without a flag): counts per status."""
        return count_by_flag(self.status, self.flags)

    def counts_by_sample(self) -> dict[str, np.ndarray]:
        """Columns sample_id (unique, sorted), certified, refuted, undecided (counts)."""
        return count_by_sample(self.status, self.sample_id)

    def columns(self) -> dict[str, np.ndarray | list]:
        """Flat columns (Parquet / pandas friendly): status and method as names, boxes as
        (n, k) arrays split into one column per entry, events as counts."""
        out: dict[str, np.ndarray | list] = {
            "sample_id": self.sample_id,
            "step_index": self.step_index,
            "flags": self.flags,
            "status": self.status_names(),
            "method": np.array(METHOD_NAMES, dtype=object)[self.method],
            "reason": self.reason,
            "fast_reason": self.fast_reason,
            "gap": self.gap,
            "position_gap": self.position_gap,
            "rotation_gap": self.rotation_gap,
            "start_gap": self.start_gap,
            "jump_gap": self.jump_gap,
            "n_events": np.array([len(e) for e in self.events]),
            "n_jump_events": np.array([len(e) for e in self.jump_events]),
            "jump_proof": self.jump_proof,
            "time_s": self.time_s,
        }
        for name in ("pose_lower", "pose_upper"):
            v = getattr(self, name)
            for k in range(v.shape[1]):
                out[f"{name}_{k}"] = v[:, k]
        return out

    @staticmethod
    def concat(parts: Sequence[BatchResult]) -> BatchResult:
        kw = {}
        for f in dataclasses.fields(BatchResult):
            kw[f.name] = np.concatenate([getattr(p, f.name) for p in parts])
        return BatchResult(**kw)


def count_by_flag(status: np.ndarray, flags: np.ndarray) -> dict[str, dict[str, int]]:
    """Per flag kind (FLAG_NAMES, a step counted under every bit it carries; "none"): counts
    per status (status: codes into STATUS_NAMES)."""
    flags = np.asarray(flags).astype(np.int64)
    out = {}
    for bit, name in FLAG_NAMES.items():
        out[name] = _count(status[(flags & bit) != 0])
    out["none"] = _count(status[flags == 0])
    return out


def count_by_sample(status: np.ndarray, sample_id: np.ndarray) -> dict[str, np.ndarray]:
    """Columns sample_id (unique, sorted), certified, refuted, undecided (counts)."""
    ids, inv = np.unique(np.asarray(sample_id), return_inverse=True)
    out = {"sample_id": ids}
    for code, name in enumerate(STATUS_NAMES):
        out[name] = np.bincount(inv[status == code], minlength=ids.size)
    return out


def _count(status: np.ndarray) -> dict[str, int]:
    c = np.bincount(status, minlength=3)
    return {name: int(c[i]) for i, name in enumerate(STATUS_NAMES)}


def _objects(items) -> np.ndarray:
    out = np.empty(len(items), dtype=object)
    for i, x in enumerate(items):
        out[i] = x
    return out


def certify_chunk(
    batch: RecordBatch,
    *,
    pose_tolerance: float = 1e-9,
    fast: bool = True,
    arb: bool = True,
    time_budget: float | None = DEFAULT_TIME_BUDGET,
    fast_options: dict | None = None,
    **arb_options,
) -> BatchResult:
    """Certify one chunk in this process: the fast pass, then `verify_step` on the rest
    (`arb_options` go to verify_step; its Kantorovich figures are off unless asked for)."""
    from ._verify import verify_step

    arb_options.setdefault("kantorovich", False)  # its figures are not part of a BatchResult
    n, m = len(batch), batch.n_cables
    t_start = time.perf_counter()
    if fast:
        fr = fast_pass(batch, pose_tolerance=pose_tolerance, **(fast_options or {}))
        status, decided, fast_reason = fr.status.copy(), fr.decided.copy(), fr.reason.copy()
        boxes = {
            k: getattr(fr, k).copy()
            for k in ("pose_lower", "pose_upper", "rotation_lower", "rotation_upper", "taut_end")
        }
        scal = {
            k: getattr(fr, k).copy()
            for k in ("gap", "position_gap", "rotation_gap", "start_gap", "jump_gap")
        }
    else:
        status = np.full(n, UNDECIDED_CODE, dtype=np.int8)
        decided = np.zeros(n, dtype=bool)
        fast_reason = np.full(n, "fast pass off", dtype=object)
        boxes = {
            "pose_lower": np.full((n, 6), np.nan),
            "pose_upper": np.full((n, 6), np.nan),
            "rotation_lower": np.full((n, 3, 3), np.nan),
            "rotation_upper": np.full((n, 3, 3), np.nan),
            "taut_end": np.zeros((n, m), dtype=bool),
        }
        scal = {k: np.full(n, np.nan) for k in ("gap", "position_gap", "rotation_gap")}
        scal.update({k: np.full(n, np.nan) for k in ("start_gap", "jump_gap")})
    reason = np.where(decided, fast_reason, "").astype(object)
    is_input = decided & np.array([r.startswith("invalid input") for r in fast_reason])
    method = np.where(is_input, INPUT, FAST).astype(np.int8)
    fast_reason = np.where(decided, "", fast_reason).astype(object)
    time_s = np.full(n, (time.perf_counter() - t_start) / max(n, 1))
    events = list(fr.events) if fast else [()] * n
    jump_events = list(fr.jump_events) if fast else [()] * n
    has_jump = np.asarray(batch.has_jump)
    jump_proof = np.full(n, "", dtype=object)
    if fast:
        proven = decided & ~is_input & has_jump & np.isfinite(fr.jump_gap)
        jump_proof[proven] = np.where(fr.jump_monotone[proven], "monotonicity", "events")
    todo = np.flatnonzero(~decided)
    if arb:
        for i in todo:
            cert = verify_step(
                batch.record(int(i)),
                pose_tolerance=pose_tolerance,
                time_budget=time_budget,
                **arb_options,
            )
            status[i] = STATUS_NAMES.index(cert.status)
            method[i] = ARB
            reason[i] = cert.reason
            time_s[i] += cert.time_s
            for k in ("pose_lower", "pose_upper", "rotation_lower", "rotation_upper", "taut_end"):
                v = getattr(cert, k)
                if v is not None:
                    boxes[k][i] = v
            for k in scal:
                scal[k][i] = getattr(cert, k)
            events[i], jump_events[i] = cert.events, cert.jump_events
            jump_proof[i] = "events" if has_jump[i] and np.isfinite(cert.jump_gap) else ""
    else:
        for i in todo:
            method[i] = FAST
            reason[i] = f"not decided by the fast pass ({fast_reason[i]})"
    return BatchResult(
        status=status,
        method=method,
        reason=reason,
        sample_id=np.asarray(batch.sample_id),
        step_index=np.asarray(batch.step_index),
        flags=np.asarray(batch.flags),
        events=_objects(events),
        jump_events=_objects(jump_events),
        jump_proof=jump_proof,
        fast_reason=fast_reason,
        time_s=time_s,
        **boxes,
        **scal,
    )


def cpu_count() -> int:
    """CPUs this process may use (the affinity mask where the platform has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def certify_batch(
    batch: RecordBatch,
    *,
    pose_tolerance: float = 1e-9,
    n_jobs: int = 1,
    chunk_size: int = CHUNK_SIZE,
    fast: bool = True,
    arb: bool = True,
    time_budget: float | None = DEFAULT_TIME_BUDGET,
    fast_options: dict | None = None,
    **arb_options,
) -> BatchResult:
    """Certify every record of a batch: the fast pass, `verify_step` for what it leaves.

    n_jobs: worker processes (joblib loky, capped at the CPU count; 1: this process);
    chunk_size: records per task at most (memory of a worker ~ a chunk; the batch is cut
    into as few chunks as that allows, of equal sizes, at least n_jobs of them); fast /
    arb: run either pass (arb=False leaves what the fast pass cannot decide `undecided`);
    time_budget: s per record on the arb path; arb_options: further `verify_step` options.
    Results in input order, independent of n_jobs and chunk_size (except time_s).

    >>> import numpy as np
    >>> from certify._float_fk import cogiro_record
    >>> recs = [cogiro_record(np.random.default_rng(i))[0] for i in range(3)]
    >>> certify_batch(RecordBatch.from_records(recs)).counts()
    {'certified': 3, 'refuted': 0, 'undecided': 0}
    """
    if n_jobs < 1:
        raise ValueError(f"n_jobs: must be >= 1, got {n_jobs}")
    n_jobs = min(n_jobs, cpu_count())
    opts = dict(
        pose_tolerance=pose_tolerance,
        fast=fast,
        arb=arb,
        time_budget=time_budget,
        fast_options=fast_options,
        **arb_options,
    )
    chunks = batch.tasks(chunk_size, n_jobs)
    if not chunks:
        return certify_chunk(batch, **opts)
    if n_jobs == 1 or len(chunks) == 1:
        parts = [certify_chunk(c, **opts) for c in chunks]
    else:
        from joblib import Parallel, delayed

        parts = Parallel(n_jobs=n_jobs, backend="loky")(
            delayed(certify_chunk)(c, **opts) for c in chunks
        )
    return BatchResult.concat(parts)
