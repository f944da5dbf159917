"""The batched Monte-Carlo engine: vmap over samples, lax.scan over time, jit once.

Loop order: time chunks outside, cache-sized sample blocks inside. The state of every sample
(a few dozen numbers) stays in memory; after each time chunk the engine folds the chunk into
per-sample metric accumulators (`cdpr_jax.engine.metrics`), per-time quantile bands across all
samples, full-resolution traces of a few chosen samples, and a bounded buffer of flagged
steps. Memory is O(samples x chunk), independent of the trajectory length.

Reproducibility: sample i draws everything from `fold_in(key, i)` (stiffness from its
fold_in 0, measurement errors from its fold_in 1, the start-pose offset from its fold_in 2),
so its draws do not depend on the number of samples, the block size, the chunk size or the
device count; its results are bit-identical across chunk sizes and device counts at equal
per-device block size (see `run_montecarlo`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import sys
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cdpr_jax._types import SampleParams
from cdpr_jax.control.laws import inner_law
from cdpr_jax.control.schedule import (
    ControllerSettings,
    WorkspaceError,
    command_schedule,
    tensions_along,
)
from cdpr_jax.engine._programs import programs_for
from cdpr_jax.engine.metrics import (
    Metric,
    check_metrics,
    finalize_all,
    init_all,
    per_sample_columns,
    update_all,
)
from cdpr_jax.engine.step import init_batch, real_length_jumps, step
from cdpr_jax.physics.kinematics import Pose
from cdpr_jax.physics.robot import Robot, check_stiffness
from cdpr_jax.physics.statics import apply_increment
from cdpr_jax.settings import FlagThresholds
from cdpr_jax.uncertainty.models import (
    InitialPoseErrorModel,
    MeasurementErrorModel,
    initial_pose_offset,
)
from cdpr_jax.uncertainty.stiffness import NominalStiffness, StiffnessModel, sample_stiffness
from certify._record import Flag

__all__ = ["Study", "MonteCarloResult", "run_montecarlo", "sample_keys", "start_tensions"]

QUANTILES = (0.05, 0.50, 0.95, 0.99)
# Flagged steps compacted per (block, chunk) inside the compiled program; more than this in one
# block-chunk are counted but not recorded (a fixed size keeps record_capacity out of the
# compiled program).
CHUNK_RECORDS = 256
# Samples per device in one compiled block unless told (docs/performance.md: 256 against 128,
# 384 and 512 at 8192 samples on 2 host devices).
DEFAULT_BLOCK = 256


def band_quantiles(signals):
    """QUANTILES of band rows (rows, samples, signals) over the samples alive at each instant
    (finite values): ((4, rows, signals) quantiles, (rows, signals) alive counts). Where every
    sample is alive, the same values as `np.quantile(signals, QUANTILES, axis=1)`, about
    twice as fast: the quantiles are taken of contiguous sorted rows (this host work runs
    beside the devices and competes with them for the CPU). Where some are lost (NaN), the
    quantiles of the alive ones (NaN where none is)."""
    ordered = np.sort(np.ascontiguousarray(np.swapaxes(signals, 1, 2)), axis=-1)
    alive = np.sum(np.isfinite(ordered), axis=-1)  # (rows, signals); NaN sorts last
    q = np.quantile(ordered, QUANTILES, axis=-1)
    for r, c in zip(*np.nonzero(alive < ordered.shape[-1]), strict=True):
        if alive[r, c]:
            q[:, r, c] = np.quantile(ordered[r, c, : alive[r, c]], QUANTILES)
    return q, alive


def band_means(signals, alive):
    """Means of band rows (rows, samples, signals) over the alive samples (NaN where none)."""
    total = np.sum(np.where(np.isfinite(signals), signals, 0.0), axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(alive > 0, total / np.maximum(alive, 1), np.nan)


@dataclasses.dataclass(frozen=True)
class Study:
    """Everything one Monte-Carlo study needs (see `run_montecarlo`).

    robot: the robot (its stiffness is the controller's assumed K unless stiffness_assumed).
    trajectory: `Circle`, `Line`, `ViaPoints`. settings: `ControllerSettings` (static).
    stiffness_model: how each sample's real stiffness is drawn. error_model: rest-length
    measurement error. gains: (Kp 1/s, kp -), default `cdpr_jax.default_gains`. thresholds: flags.
    initial_pose_error: how far from the trajectory's first pose each sample starts.
    stiffness_nominal: N/m, scalar or (m,): the nominal the real stiffness of each sample is
    drawn around (`stiffness_model`); default None: the controller's assumed stiffness
    (`stiffness_assumed`, else the robot's). Give it to assume in the controller a stiffness
    other than the real cables' nominal one (a tuned `stiffness_assumed`).
    stiffness_assumed and stiffness_nominal (N/m, scalar or (m,)) must be finite and
    positive: ValueError (naming the field) when the Study is made.
    """

    robot: Robot
    trajectory: Any
    settings: ControllerSettings = ControllerSettings()
    stiffness_model: StiffnessModel = NominalStiffness()
    error_model: MeasurementErrorModel = MeasurementErrorModel()
    gains: tuple[float, float] | None = None
    thresholds: FlagThresholds = FlagThresholds()
    stiffness_assumed: Any = None
    initial_pose_error: InitialPoseErrorModel = InitialPoseErrorModel()
    stiffness_nominal: Any = None

    def __post_init__(self):
        # a NaN, zero or negative stiffness is refused here, before any work
        for name in ("stiffness_assumed", "stiffness_nominal"):
            value = getattr(self, name)
            if value is not None:
                check_stiffness(name, value, self.robot.n_cables)


def real_stiffness_nominal(study: Study) -> np.ndarray:
    """(m,) N/m: the nominal of the study's real stiffness draws (see `Study`)."""
    m = study.robot.n_cables
    for name in ("stiffness_nominal", "stiffness_assumed"):
        k = getattr(study, name)
        if k is not None:
            return check_stiffness(name, k, m)
    return np.broadcast_to(np.asarray(study.robot.stiffness, np.float64), (m,)).copy()


@dataclasses.dataclass
class MonteCarloResult:
    """Results of `run_montecarlo` (pandas DataFrames, SI units).

    timings: setup_s, compile_s (of the chunk programs: the chunk program, and the last
    chunk's where chunk_steps does not divide the periods, each compiled once and loaded onto
    the other devices, wall clock, before the first chunk runs; 0 when an earlier run in the
    process made the same programs), run_s (compile_s included),
    sample_steps_per_s (run_s less compile_s), devices, block_size (samples per device),
    chunk_memory_bytes (arguments, outputs and temporaries of the first chunk's compiled
    program, summed over the devices: what the engine holds besides the host results).
    """

    per_sample: Any
    bands: Any
    optimal: Any
    traces: Any
    records: list
    flag_counts: dict
    timings: dict
    n_samples: int

    def summary(self, confidence: float = 0.95):
        """Mean, std, quantiles and a CI of the mean of every scalar metric; the probability
        that each cable goes slack with an exact (Clopper-Pearson) binomial interval."""
        from cdpr_jax.engine.statistics import summarize

        return summarize(self.per_sample, confidence)


def as_key(name: str, key):
    """`key` as a typed JAX PRNG key (`jax.random.key(seed)`); a legacy raw key
    (`jax.random.PRNGKey(seed)`, uint32 of shape (2,)) is wrapped, the same bits. Raises
    ValueError naming `name` for anything else (an integer seed, a batch of keys)."""
    hint = "a jax.random.key, e.g. jax.random.key(0)"
    dtype = getattr(key, "dtype", None)
    if dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
        if key.shape != ():
            raise ValueError(f"{name}: need one key ({hint}), got keys of shape {key.shape}")
        return key
    if dtype == np.uint32 and getattr(key, "shape", None) == (2,):
        return jax.random.wrap_key_data(key)
    raise ValueError(f"{name}: need {hint}, got {key!r}")


def sample_keys(key, n_samples: int, first: int = 0):
    """Per-sample keys fold_in(key, i), i = first .. first + n - 1 (independent of n).
    `key`: see `as_key`."""
    key = as_key("key", key)
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n_samples) + first)


def _params_for(study: Study, keys, settings):
    law = inner_law(settings, study.gains)
    nominal = jnp.asarray(real_stiffness_nominal(study))
    return _sample_params(
        keys, nominal, law, model=study.stiffness_model, pose_model=study.initial_pose_error
    )


@functools.partial(jax.jit, static_argnames=("model", "pose_model"))
def _sample_params(keys, nominal, law, *, model, pose_model):
    def one(k):
        stiff = sample_stiffness(model, jax.random.fold_in(k, 0), nominal)
        offset = initial_pose_offset(pose_model, jax.random.fold_in(k, 2))
        return SampleParams(stiff, jax.random.fold_in(k, 1), law, offset)

    return jax.vmap(one)(keys)


def _init_block(robot, schedule, params, *, model, settings, perturbed, metrics):
    """The start states of one device's part of a block and their (zero) metric
    accumulators, made where they will be used (no transfer)."""
    state, _ = init_batch(robot, schedule, params, model, settings, perturbed)
    return state, init_all(metrics, params.stiffness.shape[0], robot.n_cables)


class ReplayFields(NamedTuple):
    """What a replay record needs of one period (the names of `certify.StepRecord`'s
    fields): the start state, the order held, the float end state, and the equilibrium
    before the jump of the real rest lengths at its start (see
    docs/flagged-step-record.md)."""

    position_start: Any
    rotation_start: Any
    taut_start: Any
    l0_start: Any
    velocity_start: Any
    order: Any
    position_end: Any
    rotation_end: Any
    taut_end: Any
    position_before: Any
    rotation_before: Any
    taut_before: Any
    l0_before: Any


# the fields a record carries only where the real rest lengths jump
BEFORE_FIELDS = ("position_before", "rotation_before", "taut_before", "l0_before")


def _replay_fields(start, l0_start, order, position, rotation, taut, before, l0_before):
    return ReplayFields(
        start.position,
        start.rotation,
        start.taut,
        l0_start,
        start.velocity,
        order,
        position,
        rotation,
        taut,
        before.position,
        before.rotation,
        before.taut,
        l0_before,
    )


def _period_record(out):
    return _replay_fields(
        out.start,
        out.l0_start,
        out.order,
        out.position,
        out.rotation,
        out.taut,
        out.before,
        out.l0_before,
    )


class FlaggedRows(NamedTuple):
    """Flagged (period, sample) pairs of one block and chunk: a buffer of fixed capacity whose
    first rows are `valid`; step (period index), sample (global id), flags, and the replay
    fields (`ReplayFields`, a leading row axis)."""

    valid: Any
    step: Any
    sample: Any
    flags: Any
    rec: ReplayFields


def _empty_records(state, capacity):
    """A record buffer of `capacity` rows shaped like one sample's `ReplayFields` (the batched
    state is the shape template: an order and a start l0 are shaped like l0); its rows are
    marked valid at the end of the chunk."""
    like = _replay_fields(
        state, state.l0, state.l0, state.position, state.rotation, state.taut, state, state.l0
    )
    rec = jax.tree_util.tree_map(lambda x: jnp.zeros((capacity,) + x.shape[1:], x.dtype), like)
    zi = jnp.zeros((capacity,), jnp.int64)
    return FlaggedRows(jnp.zeros((capacity,), bool), zi, zi, zi, rec)


def _fold_records(buf, n, flags, out, l, sample_ids):
    """Append the flagged samples of period l to the buffer (in sample order), while it has
    room; n: the flagged steps seen so far in the chunk (returned with these added). The work
    runs only on the periods where some sample is flagged (a batch-level `lax.cond`), so a
    study without flags pays a test per period."""
    capacity = buf.step.shape[0]
    per_step = min(flags.shape[0], capacity)

    def append(b):
        (idx,) = jnp.nonzero(flags != 0, size=per_step, fill_value=-1)
        safe = jnp.maximum(idx, 0)
        # rows past the end of the buffer (or empty slots) are dropped
        row = jnp.where(idx >= 0, n + jnp.arange(per_step), capacity)

        def put(dst, src):
            return dst.at[row].set(src[safe], mode="drop")

        return b._replace(
            step=b.step.at[row].set(l, mode="drop"),
            sample=put(b.sample, sample_ids),
            flags=put(b.flags, flags),
            rec=jax.tree_util.tree_map(put, b.rec, _period_record(out)),
        )

    buf = jax.lax.cond(jnp.any(flags != 0) & (n < capacity), append, lambda b: b, buf)
    return buf, n + jnp.sum(flags != 0)


class ChunkOutput(NamedTuple):
    """What one device's chunk returns: the samples' states and metric accumulators at its
    end, the band rows (rows, samples, 1 + m), the traces of the traced samples (n_steps,
    traced, 1 + m), the flagged steps recorded (`FlaggedRows`), and the counts: flagged
    steps, then the count of each flag bit and of the rescued steps (one array, one
    transfer)."""

    state: Any
    acc: Any
    band: Any
    traces: Any
    flagged: FlaggedRows
    counts: Any


def _run_chunk(
    robot,
    schedule,
    params,
    state,
    acc,
    l_start,
    sample_ids,
    real,
    trace_idx,
    *,
    band_stride,
    settings,
    model,
    thresholds,
    n_steps,
    capacity,
    metrics,
) -> ChunkOutput:
    """Advance the samples of one device by n_steps inner periods from period l_start.

    Runs on one device: every argument with a sample axis is this device's part of a block,
    and `trace_idx` holds this device's sample index of each traced sample (-1: elsewhere).

    Nothing of size samples x periods is formed: the carry folds each period into the metric
    accumulators, the flag counts, the record buffer (the first `capacity` flagged
    (period, sample) pairs of the chunk, period-major) and the band rows (every
    `band_stride`-th period; chunks start on a multiple of it); the scan's output is the traces
    of the traced samples only."""
    n_rows = n_steps // band_stride
    m = robot.n_cables

    def body(carry, i):
        st, ac, buf, n_flag, bits, band = carry
        l = l_start + i
        st_new, out = step(robot, schedule, settings, model, thresholds, params, st, l)
        signals = jnp.concatenate([out.position_error[:, None], out.tensions], axis=1)
        flags = jnp.where(real, out.flags, 0)  # padding samples never count
        buf, n_flag = _fold_records(buf, n_flag, flags, out, l, sample_ids)
        bits = bits + jnp.stack(
            [jnp.sum((flags & int(f)) != 0) for f in Flag] + [jnp.sum(out.rescued & real)]
        )
        # period i ends row i // band_stride when (i + 1) is a multiple of band_stride; the
        # rows of an incomplete last stride go to a spare row that is dropped
        band = jax.lax.dynamic_update_index_in_dim(band, signals, i // band_stride, 0)
        traces = signals[jnp.clip(trace_idx, 0, signals.shape[0] - 1)]
        return (st_new, update_all(metrics, ac, out), buf, n_flag, bits, band), traces

    carry = (
        state,
        acc,
        _empty_records(state, capacity),
        jnp.zeros((), jnp.int64),
        jnp.zeros(len(Flag) + 1, jnp.int64),
        jnp.zeros((n_rows + 1, real.shape[0], 1 + m)),
    )
    (state, acc, buf, n_flag, bits, band), traces = jax.lax.scan(body, carry, jnp.arange(n_steps))
    return ChunkOutput(
        state,
        acc,
        band[:n_rows],
        traces,
        buf._replace(valid=jnp.arange(capacity) < n_flag),
        jnp.concatenate([n_flag[None], bits]),
    )


@jax.jit
def _start_poses(schedule, offsets):
    pose0 = Pose(schedule.desired_position[0], schedule.desired_rotation[0])
    return jax.vmap(lambda offset: apply_increment(pose0, offset))(offsets)


def start_tensions(robot, schedule, offsets, tau_min, tau_max):
    """The start poses of the offsets (n, 6) (dp m, dtheta rad): the trajectory's first pose
    moved by each (`apply_increment`, as `init_state` moves it), and the optimal tensions in
    [tau_min, tau_max] N there (a `TensionSolution` per offset; `feasible` False outside the
    static workspace; `tensions_along`: the schedule's compiled program). Returns (poses,
    tensions), batched along the offsets."""
    poses = _start_poses(schedule, jnp.asarray(offsets))
    return poses, tensions_along(robot, poses.position, poses.rotation, tau_min, tau_max)


def _check_start_poses(robot, schedule, settings, offsets, first=0) -> None:
    """Refuse a study in which some sample would start outside the static workspace
    (first: the global id of the first sample of `offsets`)."""
    _, sol = start_tensions(
        robot,
        schedule,
        offsets,
        jnp.asarray(float(settings.laws.tau_min)),
        jnp.asarray(float(settings.laws.tau_max)),
    )
    ok = np.asarray(sol.feasible)
    if not ok.all():
        bad = np.nonzero(~ok)[0]
        off = np.round(np.asarray(offsets[bad[0]]), 6).tolist()
        raise WorkspaceError(
            f"initial_pose_error: {bad.size} of {ok.size} samples start outside the static "
            f"workspace (no admissible tensions), e.g. sample {first + int(bad[0])} with offset "
            f"(dp m, dtheta rad) {off}; reduce the position/orientation spread"
        )


@functools.lru_cache(maxsize=64)
def _program(kind: str, **static):
    """The jitted one-device program (initial states or one time chunk), cached per static
    settings so that every run reuses it.

    Each device runs its own copy: `programs_for` (`cdpr_jax.engine._programs`) compiles it
    for the first device and loads that executable onto the others (jit would compile it
    once per device), ahead of the first block: the init program in `_place_blocks`, the
    chunk programs in `_prepare`.
    One-device calls are dispatched asynchronously, so every device works through its own
    queue of blocks while the host folds in the previous chunk; a multi-device program
    (`shard_map`) runs synchronously on the CPU client and makes each device wait for the
    slowest at every block (see docs/performance.md)."""
    fn = _init_block if kind == "init" else _run_chunk
    return jax.jit(functools.partial(fn, **static))


def _memory(programs) -> dict:
    """Arguments, outputs and temporaries (bytes) of one chunk's programs, summed over the
    devices."""
    sizes: dict = {}
    for program in programs:
        stats = program.memory_analysis()
        for name, v in (
            ("arguments", stats.argument_size_in_bytes),
            ("outputs", stats.output_size_in_bytes),
            ("temporaries", stats.temp_size_in_bytes),
        ):
            sizes[name] = sizes.get(name, 0) + int(v)
    return sizes


class _Plan(NamedTuple):
    """How the samples are cut: blocks of `block` samples, each sharded over the devices
    (`per_device` samples each: device d holds the block's samples d * per_device ..
    (d + 1) * per_device - 1, and runs its own program on them); the last block is padded."""

    devices: tuple
    per_device: int
    block: int
    n_blocks: int
    shard: Any

    @property
    def padded(self) -> int:
        return self.n_blocks * self.block


def _plan(n_samples, devices, block_size, fixed_block) -> _Plan:
    devices = tuple(jax.local_devices() if devices is None else devices)
    per_device = DEFAULT_BLOCK if block_size is None else block_size
    if per_device < 1:
        raise ValueError(f"block_size: must be >= 1 sample per device, got {block_size}")
    if not fixed_block:
        per_device = min(per_device, math.ceil(n_samples / len(devices)))
    block = per_device * len(devices)
    shard = jax.sharding.NamedSharding(
        jax.sharding.Mesh(np.array(devices), ("samples",)), jax.sharding.PartitionSpec("samples")
    )
    return _Plan(devices, per_device, block, math.ceil(n_samples / block), shard)


@dataclasses.dataclass
class _Block:
    """One device's part of one block: its inputs (params, global sample ids, real: not
    padding, trace: its index of each traced sample, -1 elsewhere) and its running state and
    metric accumulators."""

    params: Any
    state: Any
    acc: Any
    ids: Any
    real: Any
    trace: Any


def _host_params(params):
    """The per-sample inputs as NumPy arrays, the PRNG keys as their raw data, and the keys'
    implementation: they are sliced into blocks on the host (a slice of a device array is
    one dispatched operation per leaf and block)."""
    key_impl = jax.random.key_impl(params.error_key)
    host = params._replace(error_key=jax.random.key_data(params.error_key))
    return jax.tree_util.tree_map(np.asarray, host), key_impl


def _place_blocks(plan, params_host, key_impl, fixed, init, n_samples, first_sample, traced):
    """blocks[b][d]: block b's part on device d, its inputs placed there and its start states
    made there (the init program)."""
    ids = np.arange(plan.padded)
    ids_host = np.minimum(ids, n_samples - 1)

    def split(tree):
        """Each device's part of a block (in device order): the slice of the sample axis that
        the sharding gives the device, as a one-device array there. `tree`: NumPy arrays."""
        return [
            jax.tree_util.tree_map(
                lambda x: jax.device_put(x[plan.shard.devices_indices_map(x.shape)[dev]], dev),
                tree,
            )
            for dev in plan.devices
        ]

    def split_params(sl):
        parts = split(jax.tree_util.tree_map(lambda x: x[sl], params_host))
        return [
            p._replace(error_key=jax.random.wrap_key_data(p.error_key, impl=key_impl))
            for p in parts
        ]

    blocks = []
    for b in range(plan.n_blocks):
        sl = slice(b * plan.block, (b + 1) * plan.block)
        parts = zip(
            split_params(sl),
            split(first_sample + ids_host[sl]),
            split(ids[sl] < n_samples),
            strict=True,
        )
        parts = list(parts)
        if b == 0:  # one compile, loaded onto every device (all blocks have the same shapes)
            programs, _ = programs_for(
                init, [(*fixed[d], p_bd) for d, (p_bd, _, _) in enumerate(parts)], plan.devices
            )
        row = []
        for d, (p_bd, ids_bd, real_bd) in enumerate(parts):
            lo = b * plan.block + d * plan.per_device
            # this device's sample index of each traced sample (-1: not on this device)
            local = [i - lo if lo <= i < lo + plan.per_device else -1 for i in traced] or [-1]
            state_bd, acc_bd = programs[d](*fixed[d], p_bd)
            trace = jax.device_put(np.asarray(local, np.int64), plan.devices[d])
            row.append(_Block(p_bd, state_bd, acc_bd, ids_bd, real_bd, trace))
        blocks.append(row)
    return blocks


@dataclasses.dataclass
class _Probe:
    """Compile seconds of the chunk programs (wall clock: one compile per chunk length,
    loaded onto the other devices; 0 when an earlier run in the process made the same
    programs) and memory (summed over the devices) of the first chunk's program (None until
    it is made)."""

    compile_s: float = 0.0
    chunk_bytes: dict | None = None


def _chunk_args(fixed, d, blk, l_start_d):
    """The arguments of device d's chunk program on its part `blk` of a block."""
    state = (blk.params, blk.state, blk.acc)
    return (*fixed[d], *state, l_start_d[d], blk.ids, blk.real, blk.trace)


def _chunk_programs(chunk_fn, blocks, fixed, devices, l_start):
    """(programs, seconds, l_start_d): the devices' programs of `chunk_fn`, made for the
    first block (`programs_for`: every block has the same shapes; seconds 0 where they were
    made before), and the start period placed on each device."""
    l_start_d = [jax.device_put(np.int64(l_start), dev) for dev in devices]
    args = [_chunk_args(fixed, d, blk, l_start_d) for d, blk in enumerate(blocks[0])]
    programs, seconds = programs_for(chunk_fn, args, devices)
    return programs, seconds, l_start_d


def _prepare(chunk_fn, blocks, fixed, devices, probe):
    """Make the devices' programs of one chunk length ahead of the run; the probe adds their
    compile seconds, and takes the memory of the first chunk length's."""
    if not blocks:
        return
    programs, seconds, _ = _chunk_programs(chunk_fn, blocks, fixed, devices, 0)
    probe.compile_s += seconds
    if probe.chunk_bytes is None:
        probe.chunk_bytes = _memory(programs)


def _dispatch(chunk_fn, blocks, fixed, devices, l_start):
    """Queue one chunk of every block on its devices (asynchronously), advancing each block's
    state and accumulators; returns the pending outputs, pending[b][d] (`ChunkOutput`)."""
    if not blocks:
        return []
    programs, _, l_start_d = _chunk_programs(chunk_fn, blocks, fixed, devices, l_start)
    pending = []
    for row in blocks:
        outs = []
        for d, blk in enumerate(row):
            out = programs[d](*_chunk_args(fixed, d, blk, l_start_d))
            blk.state, blk.acc = out.state, out.acc
            outs.append(out)
        pending.append(outs)
    return pending


def _fetch(parts):
    """The devices' parts of one block's output (device-major), on the host."""
    return jax.tree_util.tree_map(lambda *x: np.concatenate([np.asarray(v) for v in x]), *parts)


@dataclasses.dataclass
class _HostFold:
    """The host's reductions of every chunk's outputs, folded in while the devices work on
    the next one: the flag counts, the records (kept, and given to the sink), the band rows
    and the traces (pandas frames)."""

    study: Study
    plan: _Plan
    n_samples: int
    first_sample: int
    traced: list
    stiff: np.ndarray
    band_stride: int
    band_gather: Any
    record_capacity: int
    record_sink: Any
    record_cls: Any
    counts: np.ndarray = dataclasses.field(
        default_factory=lambda: np.zeros(len(Flag) + 1, np.int64)
    )
    n_flagged: int = 0
    n_sunk: int = 0  # flagged steps handed to record_sink
    records: list = dataclasses.field(default_factory=list)
    band_rows: list = dataclasses.field(default_factory=list)
    trace_rows: list = dataclasses.field(default_factory=list)

    def chunk(self, pending, l_start, n_steps):
        settings, m = self.study.settings, self.study.robot.n_cables
        signals, traces = [], {}
        for b, outs in enumerate(pending):
            signals.append(self._block(b, outs, traces))
        signals = np.concatenate(signals, axis=1)  # (rows, samples, 1 + m)
        if self.band_gather is not None:
            signals = self.band_gather(signals)
        t_steps = (l_start + np.arange(n_steps) + 1) * settings.timing.dt2
        t_band = t_steps[self.band_stride - 1 :: self.band_stride]
        if len(t_band):
            self.band_rows += _band_frames(signals, t_band, m)
        for i in self.traced:
            self.trace_rows.append(
                _frame(
                    {
                        "sample_id": self.first_sample + i,
                        "t_s": t_steps,
                        "position_error_m": traces[i][:, 0],
                        **{f"tension_{c + 1}_N": traces[i][:, 1 + c] for c in range(m)},
                    }
                )
            )

    def _block(self, b, outs, traces):
        """Fold in one block's outputs (outs[d]: device d's); returns its band rows of the
        real samples. Only what is needed comes back to the host (each transfer has a fixed
        cost): the traces of the blocks that hold a traced sample, the records until the
        buffer is full; the band rows and flag counts always."""
        block, per_device = self.plan.block, self.plan.per_device
        block_counts = sum(np.asarray(o.counts) for o in outs)
        self.n_flagged += int(block_counts[0])
        self.counts += block_counts[1:]
        real = min(block, self.n_samples - b * block)
        band = np.concatenate([np.asarray(o.band) for o in outs], axis=1)
        for j, i in enumerate(self.traced):
            i_local = i - b * block
            if 0 <= i_local < block:
                trace = outs[i_local // per_device].traces  # (n_steps, traced, 1 + m)
                traces[i] = np.asarray(trace)[:, j]
        want = len(self.records) < self.record_capacity or self.record_sink is not None
        if want and block_counts[0] > 0:
            # device-major: the order of a run on one device with the same per-device block
            self._records(_fetch([o.flagged for o in outs]))
        return band[:, :real]

    def _records(self, rows):
        study, settings = self.study, self.study.settings
        if self.record_sink is not None:  # ---- the record sink (streaming) ----
            sunk = _record_batch(
                rows, study.robot, settings, self.stiff, self.n_samples, study, self.first_sample
            )
            if sunk is not None:
                self.n_sunk += len(sunk)
                self.record_sink(sunk)
        if len(self.records) < self.record_capacity:
            _take_records(
                rows,
                self.records,
                self.record_capacity,
                study.robot,
                settings,
                self.stiff,
                self.n_samples,
                self.record_cls,
                real_length_jumps(study.error_model),
                first=self.first_sample,
            )


def _frame(columns):
    import pandas as pd

    return pd.DataFrame(columns)


def _band_frames(signals, t_band, m):
    """The band rows of one chunk (rows, samples, 1 + m) as one frame per signal: the alive
    count, the mean and the QUANTILES over the alive samples at each band instant."""
    q, alive = band_quantiles(signals)  # (4, rows, 1 + m), (rows, 1 + m)
    all_alive = bool((alive == signals.shape[1]).all())
    mean = signals.mean(axis=1) if all_alive else band_means(signals, alive)
    names = ["position_error_m"] + [f"tension_{i + 1}_N" for i in range(m)]
    return [
        _frame(
            {
                "t_s": t_band,
                "signal": name,
                "n_alive": alive[:, j],
                "mean": mean[:, j],
                **{f"q{int(round(qq * 100)):02d}": q[i, :, j] for i, qq in enumerate(QUANTILES)},
            }
        )
        for j, name in enumerate(names)
    ]


def _per_sample_frame(metrics, blocks, duration, n_samples, first_sample, stiff):
    """The per-sample table: the ids, every metric's columns (`per_sample_columns`) and the
    real stiffness of every cable."""
    values = [finalize_all(metrics, blk.acc, duration) for row in blocks for blk in row]
    per = {k: np.concatenate([v[k] for v in values], axis=0)[:n_samples] for k in values[0]}
    cols: dict[str, Any] = {"sample_id": first_sample + np.arange(n_samples)}
    cols.update(per_sample_columns(metrics, per))
    for i in range(stiff.shape[1]):
        cols[f"stiffness_{i + 1}_N_per_m"] = stiff[:n_samples, i]
    return _frame(cols)


def _optimal_frame(schedule, settings, band_stride, m):
    """The optimal tensions at the desired poses, at the band instants (and t = 0)."""
    opt = np.asarray(schedule.optimal_tension)
    t_all = np.arange(settings.timing.n_inner + 1) * settings.timing.dt2
    sel = (np.arange(settings.timing.n_inner + 1) % band_stride) == 0
    return _frame(
        {"t_s": t_all[sel], **{f"optimal_tension_{i + 1}_N": opt[sel, i] for i in range(m)}}
    )


def _check_int(name, value, minimum):
    """Refuse (ValueError naming `name`) a value that is not an integer >= minimum (a bool,
    a float such as 2.0 or 2.5, included)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name}: must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name}: must be >= {minimum}, got {value}")


def _check_options(
    n_samples,
    chunk_steps,
    band_stride,
    record_sink,
    sink_capacity,
    *,
    record_capacity,
    block_size,
    trace_samples,
    first_sample,
    band_gather,
):
    """Refuse bad arguments of `run_montecarlo` (ValueError naming the argument) before any
    work. block_size None: the default; sink_capacity None: SINK_RECORDS."""
    _check_int("n_samples", n_samples, 1)
    _check_int("chunk_steps", chunk_steps, 1)
    _check_int("band_stride", band_stride, 1)
    _check_int("record_capacity", record_capacity, 0)
    _check_int("first_sample", first_sample, 0)
    if block_size is not None:
        _check_int("block_size", block_size, 1)
    if record_sink is not None and not callable(record_sink):
        raise ValueError("record_sink: must be callable, with sink_capacity >= 1")
    if sink_capacity is not None:
        _check_int("sink_capacity", sink_capacity, 1)
    if chunk_steps % band_stride:
        raise ValueError(
            f"chunk_steps: must be a multiple of band_stride ({band_stride}), got {chunk_steps}"
        )
    try:
        trace = list(trace_samples)
    except TypeError:
        raise ValueError(
            f"trace_samples: must be a sequence of sample ids, got {trace_samples!r}"
        ) from None
    # a slice of a study (first_sample, band_gather) traces global ids of the whole study
    whole = first_sample == 0 and band_gather is None
    for i in trace:
        if isinstance(i, bool) or not isinstance(i, numbers.Integral):
            raise ValueError(f"trace_samples: sample ids must be integers, got {i!r}")
        if i < 0 or (whole and i >= n_samples):
            where = f"[0, {n_samples})" if whole else ">= 0 (global ids)"
            raise ValueError(f"trace_samples: sample id {i} is not in {where}")


def run_montecarlo(
    study: Study,
    n_samples: int,
    key,
    *,
    chunk_steps: int = 500,
    block_size: int | None = None,
    trace_samples: tuple[int, ...] = (0,),
    record_capacity: int = 1000,
    band_stride: int = 10,
    progress: bool = True,
    devices=None,
    record_sink=None,
    sink_capacity: int | None = None,
    first_sample: int = 0,
    fixed_block: bool = False,
    band_gather=None,
    metrics: tuple[Metric, ...] | None = None,
) -> MonteCarloResult:
    """Run `n_samples` uncertainty samples of the two-loop controller on the study's trajectory.

    Args:
        study: the `Study`. n_samples: number of samples. key: a `jax.random.key` (see `as_key`).
        chunk_steps: inner periods per compiled time chunk (memory ~ samples x chunk).
        block_size: samples per device in one compiled block (default 256: measured the
            fastest on CPU, see docs/performance.md; fewer when there are fewer samples).
            Results are bit-identical for any chunk size and any device count at equal
            block_size (each device then runs the same program on the same samples); another
            block_size changes XLA's vectorisation and so the rounding (differences ~1e-11
            relative).
        trace_samples: sample ids whose full-resolution traces are kept.
        record_capacity: the most flagged-step records kept (counts are always complete).
        band_stride: quantile bands every `band_stride` inner periods.
        progress: a progress bar per chunk on a terminal (stderr).
        devices: devices to shard the sample axis over (default: all local devices).
        record_sink: a callable given every flagged step as it is computed, once per block
            and time chunk that has some: a `certify.RecordBatch` of those steps (compact
            arrays, the robot's arrays shared; no per-step Python object), in the order of
            `records`. The compiled chunk then holds up to `sink_capacity` flagged steps
            per device, block and chunk (the steps beyond are counted in flag_counts
            "sink_dropped"). None: no sink (records are kept up to `record_capacity`).
        sink_capacity: flagged steps per block and time chunk delivered to the sink
            per device (default SINK_RECORDS, 16384).
        first_sample, fixed_block, band_gather: for one slice of a study run over several
            processes (`experiments._distributed`): the samples are the global sample ids
            first_sample .. first_sample + n_samples - 1 (their keys, ids, traces and
            records those of the whole study; trace_samples are global ids);
            fixed_block keeps block_size samples per device even when there are fewer
            samples (so that every process runs the program of the whole study);
            band_gather(rows) receives this slice's band rows (rows, n_samples, signals)
            of every time chunk and returns those of all samples of the study in id order,
            of which the bands are taken (it is called at every chunk, in every process).
        metrics: the per-sample metrics (`Metric` objects; default `METRICS`, see
            `cdpr_jax.engine.metrics`): their columns make per_sample.

    Returns:
        A `MonteCarloResult`.
    """
    from certify import StepRecord

    key = as_key("key", key)
    _check_options(
        n_samples,
        chunk_steps,
        band_stride,
        record_sink,
        sink_capacity,
        record_capacity=record_capacity,
        block_size=block_size,
        trace_samples=trace_samples,
        first_sample=first_sample,
        band_gather=band_gather,
    )
    sink_capacity = SINK_RECORDS if sink_capacity is None else int(sink_capacity)
    metrics = check_metrics(metrics)
    settings, robot = study.settings, study.robot
    m = robot.n_cables
    plan = _plan(n_samples, devices, block_size, fixed_block)
    devices = plan.devices
    t0 = time.perf_counter()
    schedule = command_schedule(robot, study.trajectory, settings, study.stiffness_assumed)
    params = _params_for(study, sample_keys(key, plan.padded, first_sample), settings)
    params_host, key_impl = _host_params(params)
    # everything a chunk reads is placed on its device once: an argument left elsewhere
    # would be copied at every call, behind the computations already queued
    fixed = [jax.device_put((robot, schedule), dev) for dev in devices]
    perturbed = study.initial_pose_error.active
    if perturbed:
        _check_start_poses(
            robot, schedule, settings, params.initial_offset[:n_samples], first_sample
        )
    init = _program(
        "init", model=study.error_model, settings=settings, perturbed=perturbed, metrics=metrics
    )
    # local indices of the traced samples of this slice (global ids: first_sample + i)
    traced = [i - first_sample for i in trace_samples if 0 <= i - first_sample < n_samples]
    blocks = _place_blocks(
        plan, params_host, key_impl, fixed, init, n_samples, first_sample, traced
    )
    setup_s = time.perf_counter() - t0

    n_total = settings.timing.n_inner
    chunks = [(s, min(chunk_steps, n_total - s)) for s in range(0, n_total, chunk_steps)]
    host = _HostFold(
        study,
        plan,
        n_samples,
        first_sample,
        traced,
        params_host.stiffness,
        band_stride,
        band_gather,
        record_capacity,
        record_sink,
        StepRecord,
    )
    probe = _Probe()
    capacity = CHUNK_RECORDS if record_sink is None else sink_capacity

    def chunk_fn(n_steps):
        return _program(
            "chunk",
            band_stride=band_stride,
            settings=settings,
            model=study.error_model,
            thresholds=study.thresholds,
            n_steps=n_steps,
            capacity=min(capacity, n_steps * plan.per_device),
            metrics=metrics,
        )

    def dispatch(c):
        l_start, n_steps = chunks[c]
        return _dispatch(chunk_fn(n_steps), blocks, fixed, devices, l_start)

    bar = _progress(len(chunks), progress)
    t_run = time.perf_counter()
    # every chunk program is made before the first chunk is queued (the last chunk's is
    # another where chunk_steps does not divide the periods): each compile counts in
    # compile_s, and none runs beside the devices' work
    for n_steps in dict.fromkeys(n for _, n in chunks):
        _prepare(chunk_fn(n_steps), blocks, fixed, devices, probe)
    # all blocks of chunk c + 1 are queued before the results of chunk c are read: the
    # devices keep working while the host folds them in (bands, traces, records)
    pending = dispatch(0) if chunks else []
    for c, (l_start, n_steps) in enumerate(chunks):
        upcoming = dispatch(c + 1) if c + 1 < len(chunks) else []
        host.chunk(pending, l_start, n_steps)
        bar.update(1)
        pending = upcoming
    bar.close()
    run_s = time.perf_counter() - t_run

    per_sample = _per_sample_frame(
        metrics, blocks, settings.timing.duration, n_samples, first_sample, host.stiff
    )
    steps_total = n_samples * n_total
    timings = {
        "setup_s": setup_s,
        "compile_s": probe.compile_s,
        "run_s": run_s,
        "sample_steps_per_s": steps_total / max(run_s - probe.compile_s, 1e-9),
        "devices": [str(d) for d in devices],
        "block_size": plan.per_device,
        "chunk_memory_bytes": probe.chunk_bytes or {},
    }
    counts, n_flagged, records, n_sunk = host.counts, host.n_flagged, host.records, host.n_sunk
    flag_counts = {
        "flagged_steps": int(n_flagged),
        # per flag kind, the sample-periods that carry it
        **{f.kind: int(counts[i]) for i, f in enumerate(Flag)},
        # sample-periods where some FK solve left the fast path for the rescue (more Newton
        # iterations, the damped FK, the continuation of a jump): where the time goes
        "rescued_steps": int(counts[len(Flag)]),
        "records_kept": len(records),
        "records_dropped": int(n_flagged - len(records)),
    }
    if record_sink is not None:
        flag_counts["sink_records"] = int(n_sunk)
        flag_counts["sink_dropped"] = int(n_flagged - n_sunk)
    return MonteCarloResult(
        per_sample=per_sample,
        bands=_concat(host.band_rows),
        optimal=_optimal_frame(schedule, settings, band_stride, m),
        traces=_concat(host.trace_rows),
        records=records,
        flag_counts=flag_counts,
        timings=timings,
        n_samples=n_samples,
    )


def _concat(frames):
    import pandas as pd

    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _take_records(
    buf, records, capacity, robot, settings, stiff, n_samples, record_cls, jumps, first=0
) -> None:
    """Append the valid rows of one block's record buffer (`FlaggedRows`) to `records` as
    `record_cls` (`certify.StepRecord`), up to `capacity` in all; stiff: every sample's real
    stiffness; jumps: the real rest lengths jump at the start of every period (the records
    then carry the equilibrium before the jump, which certify follows by continuation);
    first: the global id of the slice's first sample (the buffer's sample ids are global)."""
    valid = np.asarray(buf.valid)
    if not valid.any():
        return
    sample = np.asarray(buf.sample)
    step_ = np.asarray(buf.step)
    flags = np.asarray(buf.flags)
    rec = _replay_arrays(buf.rec, jumps)
    a, bpts = np.asarray(robot.exit_points), np.asarray(robot.platform_points)
    u = np.full(robot.n_cables, settings.actuator.time_constant)
    seen = set()
    for j in np.nonzero(valid)[0]:
        sid = int(sample[j])
        if sid - first >= n_samples or (sid, int(step_[j])) in seen:
            continue
        seen.add((sid, int(step_[j])))
        if len(records) >= capacity:
            break
        records.append(
            record_cls(
                sample_id=sid,
                step_index=int(step_[j]),
                t0=float(step_[j]) * settings.timing.dt2,
                dt=settings.timing.dt2,
                exit_points=a,
                platform_points=bpts,
                mass=float(robot.mass),
                centre_of_mass=np.asarray(robot.centre_of_mass),
                gravity=float(robot.gravity),
                stiffness=stiff[sid - first],
                time_constant=u,
                flags=int(flags[j]),
                **{name: x[j] for name, x in rec.items()},
            )
        )


def _replay_arrays(rec: ReplayFields, jumps: bool, rows=slice(None)) -> dict[str, np.ndarray]:
    """The replay fields of the buffer's `rows` a record carries, as NumPy arrays by name (the
    configurations as booleans); the equilibrium before the jump only where the real rest
    lengths jump."""
    out = {}
    for name, x in rec._asdict().items():
        if jumps or name not in BEFORE_FIELDS:
            x = np.asarray(x)[rows]
            out[name] = x.astype(bool) if name.startswith("taut_") else x
    return out


# ---- the record sink (streaming certification): one RecordBatch per block and chunk ----
# flagged steps per device, block and time chunk for a record sink (the main job flags about
# 5,000 per device and chunk of 500 periods; a buffer row is ~100 floats)
SINK_RECORDS = 16384


def _record_batch(buf, robot, settings, stiff, n_samples, study, offset=0):
    """The valid rows of one block's record buffer (`FlaggedRows`) as a `certify.RecordBatch`
    (vectorised, the same rows and order as `_take_records`); None if there is none. offset:
    the global id of the slice's first sample (the buffer's sample ids are global)."""
    from certify import RecordBatch

    valid = np.asarray(buf.valid)
    sample = np.asarray(buf.sample)
    step_ = np.asarray(buf.step)
    keep = valid & (sample - offset < n_samples)
    if not keep.any():
        return None
    idx = np.flatnonzero(keep)
    # a (sample, step) pair once (the first row), as in _take_records
    _, first = np.unique(np.stack([sample[idx], step_[idx]], axis=1), axis=0, return_index=True)
    idx = idx[np.sort(first)]
    n, m = idx.size, robot.n_cables
    sid, steps = sample[idx].astype(np.int64), step_[idx].astype(np.int64)
    jumps = real_length_jumps(study.error_model)
    return RecordBatch(
        exit_points=np.asarray(robot.exit_points, dtype=float),
        platform_points=np.asarray(robot.platform_points, dtype=float),
        mass=float(robot.mass),
        centre_of_mass=np.asarray(robot.centre_of_mass, dtype=float),
        gravity=float(robot.gravity),
        sample_id=sid,
        step_index=steps,
        t0=steps * settings.timing.dt2,
        dt=np.full(n, settings.timing.dt2),
        stiffness=np.asarray(stiff, dtype=float)[sid - offset],
        time_constant=np.full((n, m), settings.actuator.time_constant),
        flags=np.asarray(buf.flags)[idx].astype(np.int64),
        **({"has_jump": np.ones(n, dtype=bool)} if jumps else {}),
        **_replay_arrays(buf.rec, jumps, idx),
    )


# ---- end of the record sink --------------------------------------------------------------


class _NoBar:
    def update(self, n):
        pass

    def close(self):
        pass


def _progress(total, enabled):
    if not enabled or not sys.stderr.isatty():
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, unit="chunk", desc="Monte Carlo", file=sys.stderr)
