"""One inner control period for a batch of samples: the kernel of `simulate` and of the
Monte-Carlo engine.

The state of every sample is carried explicitly with a leading sample axis, so that the rare
expensive work (the damped re-solve of a sample whose fixed Newton iterations missed the
tolerance, the location of configuration changes in time) runs only on the periods where some
sample of the batch needs it (a `lax.cond` on the whole batch), not on every period.
"""

from __future__ import annotations

import enum
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from cdpr_jax._types import FKSolution, SampleParams, SimState, StepOutput
from cdpr_jax.control.actuator import actuator_rest_length, actuator_velocity, clip_order
from cdpr_jax.control.laws import LawInputs
from cdpr_jax.control.schedule import CommandSchedule
from cdpr_jax.physics.kinematics import Pose, cable_vectors
from cdpr_jax.physics.linalg import cholesky_solve, spd_factor
from cdpr_jax.physics.newton_rows import factor_at, newton_rows, safeguarded_rows
from cdpr_jax.physics.robot import Robot
from cdpr_jax.physics.statics import (
    MAX_ROTATION,
    apply_increment,
    default_max_translation,
    residual_tolerance,
    solve_equilibrium,
    static_terms,
)
from cdpr_jax.physics.tension import optimal_tensions, rest_length_command
from cdpr_jax.settings import ControllerSettings, FlagThresholds
from cdpr_jax.uncertainty.models import (
    MeasurementErrorModel,
    measured_rest_length,
    measurement_error,
)
from cdpr_jax.uncertainty.models import real_rest_length as _real_rest_length
from certify._record import Flag

__all__ = [
    "SampleParams",
    "SimState",
    "StepOutput",
    "FlagThresholds",
    "LossReason",
    "init_state",
    "init_batch",
    "step",
]

# The samples of a batch whose first Newton iterations were not accepted are gathered in
# groups: EXTRA_GROUP of them get the extra Newton iterations (on rows), RESCUE_GROUP of those
# still not accepted the damped FK (see `_solve_batch`).
EXTRA_GROUP = 32
RESCUE_GROUP = 4
# Iteration limit of the damped FK inside a period (its trust region: `_damped_max_step`).
DAMPED_ITERATIONS = 60


def _newton_fixed(robot, l0, k, pose: Pose, n_iter: int, tol) -> FKSolution:
    """`n_iter` undamped Newton iterations from a warm start (one sample), then the residual
    at the end: the `FKSolution` (its reach measured from the start pose).

    Positive definiteness and the condition estimate come from the Cholesky factor of the
    last iteration (at a pose within the last, round-off-sized, Newton step of the returned
    one), so the end pose costs a residual evaluation only: the stiffness matrix there is
    never formed (XLA drops it), which saves a third of the work with 2 iterations.

    This is the readable per-sample kernel (under `vmap` for the rescue, the event search and
    the tests); the batch's fixed and extra iterations run the same mathematics laid out on
    rows of samples, `newton_rows`, which XLA vectorises.
    """
    factor, ok = None, None
    origin, reach = pose.position, jnp.zeros(())
    for _ in range(n_iter):
        terms = static_terms(robot, l0, k, pose)
        h = 0.5 * (terms.hessian + terms.hessian.T)
        factor, ok = spd_factor(h)
        dx = jnp.where(ok, cholesky_solve(factor, terms.residual), 0.0)
        pose = apply_increment(pose, dx)
        reach = jnp.maximum(reach, jnp.linalg.norm(pose.position - origin))  # NaN propagates
    terms = static_terms(robot, l0, k, pose)
    if factor is None:
        factor, ok = spd_factor(0.5 * (terms.hessian + terms.hessian.T))
    diag = jnp.abs(jnp.diagonal(factor))
    cond = jnp.where(ok, (jnp.max(diag) / jnp.min(diag)) ** 2, jnp.inf)
    rnorm = jnp.linalg.norm(terms.residual)
    converged = (
        (rnorm <= residual_tolerance(tol, l0, k)) & ok & jnp.all(jnp.isfinite(pose.position))
    )
    return FKSolution(pose, terms, rnorm, converged, cond, reach)


class LossReason(enum.IntEnum):
    """Why a sample is lost (StepOutput.loss_reason, the per-sample `loss_reason`): a code,
    not a bit set (a period keeps the largest). NONE: not lost (this period);
    NO_EQUILIBRIUM: the damped solver from the previous pose (along the continuation path of
    a jump) found no equilibrium; FOLD: the nearest equilibrium it found is farther than
    `branch_radius` (or unstable): the branch ends in a fold, the quasi-static model cannot
    say where the platform goes."""

    NONE = 0
    NO_EQUILIBRIUM = 1
    FOLD = 2


#: code -> name in per_sample (``no_equilibrium``, ``fold``), for the codes of a lost sample
LOSS_REASONS = {int(r): r.name.lower() for r in LossReason if r != LossReason.NONE}


def _damped_max_step(settings: ControllerSettings) -> float:
    """m, the trust region of one damped iteration inside a period: a quarter of the branch
    radius, so that the energy descent follows the platform's own branch."""
    return 0.25 * settings.solver.branch_radius


def _damped(robot, l0, k, pose0: Pose, settings: ControllerSettings):
    """The damped, energy-decreasing FK from `pose0` (one sample), then one Newton iteration
    for the end residual and condition: (FKSolution, its reach the distance of the end pose
    from `pose0`; whether the equilibrium is stable)."""
    tol = settings.solver.newton_tol
    eq = solve_equilibrium(
        robot,
        l0,
        pose0,
        k,
        tol=tol,
        rtol=0.0,
        max_iter=DAMPED_ITERATIONS,
        max_translation=_damped_max_step(settings),
    )
    solved = _newton_fixed(robot, l0, k, Pose(eq.position, eq.rotation), 1, tol)
    reach = jnp.linalg.norm(solved.pose.position - pose0.position)
    return solved._replace(reach=reach), eq.stable


# The rescue's damped FK and the extra iterations are traced once per program, not once per
# FK solve of a period (the jump's and the period's, and each piece of the continuation):
# each is a `jax.jit` function on a whole group, whose trace (and batching, and lowering) JAX
# keeps for the arguments' shapes and the static settings, so that the later calls in the
# same program reuse it (docs/performance.md, "Compilation").
@functools.partial(jax.jit, static_argnames=("settings",))
def _damped_group(robot, l0, k, pose0: Pose, settings: ControllerSettings):
    """`_damped` for a group of samples (leading axis), without the stiffness matrix at the
    end pose (`_without_matrix`): (FKSolution, stable)."""
    solved, stable = jax.vmap(lambda a, b, p: _damped(robot, a, b, p, settings))(l0, k, pose0)
    return _without_matrix(solved), stable


def _continuation(robot, l0_before, l0, k, pose0: Pose, settings: ControllerSettings):
    """The equilibrium after a jump of the rest lengths, followed as the model defines it (a
    group of samples, leading axis): the rest lengths move along the straight path
    l0(lam) = l0_before + lam (l0 - l0_before), lam = 1/n .. 1 in n = `settings.solver.jump_pieces`
    pieces, each solved by the damped FK from the equilibrium of the piece before (from
    `pose0`, the equilibrium before the jump, for the first). The path is lost where a piece
    finds no equilibrium or one farther than `branch_radius` from the pose it started from (a
    fold).

    Returns (FKSolution at lam = 1, ok, found): ok, every piece converged to a
    stable equilibrium within `branch_radius` of its start; found, the distance from `pose0`
    of the last equilibrium found (nan: none)."""
    n = settings.solver.jump_pieces
    radius = settings.solver.branch_radius

    def piece(carry, lam):
        pose, ok, found = carry
        l0_lam = l0_before + lam * (l0 - l0_before)
        solved, stable = _damped_group(robot, l0_lam, k, pose, settings=settings)
        end, conv = solved.pose, solved.converged
        step = jnp.linalg.norm(end.position - pose.position, axis=-1)
        good = conv & stable & (step <= radius)
        # the first piece that fails: how far the equilibrium it found is (nan: none found)
        dist = jnp.linalg.norm(end.position - pose0.position, axis=-1)
        found = jnp.where(ok & ~good & conv, dist, found)
        # after a failed piece the path stays where it failed (the rest are not meaningful)
        pose = Pose(*(_select(ok & good, a, b) for a, b in zip(end, pose, strict=True)))
        return (pose, ok & good, found), solved

    g = l0.shape[0]
    lams = jnp.arange(1, n + 1, dtype=jnp.float64) / n
    start = (pose0, jnp.ones(g, bool), jnp.full(g, jnp.nan))
    (_, ok, found), pieces = jax.lax.scan(piece, start, lams)
    last = jax.tree_util.tree_map(lambda x: x[-1], pieces)
    return last, ok, found


def _solve_batch(
    robot,
    l0,
    k,
    pose: Pose,
    settings: ControllerSettings,
    increment=None,
    jump_from=None,
    with_factor=False,
):
    """FK for a batch: (FKSolution, loss_reason (S,) int, found (S,) m, rescued (S,) bool),
    and with `with_factor` the packed Cholesky factor (S, 21) of stage 1's last iteration
    (the next jump's tangent predictor: `newton_rows`' factor_before).

    `pose`: the previous equilibrium. Three stages, each only for the samples the one before
    did not settle:

    1. all samples: `newton_iterations` Newton iterations on rows (`newton_rows`) from the
       warm start: `pose` moved by `increment` (the secant predictor), or, with
       `jump_from` = (l0_before, taut_before) (the rest lengths jumped at the start of the
       period from l0_before, whose equilibrium `pose` is, with the cables taut_before taut),
       after a first iteration that is the tangent predictor of the continuation in the rest
       lengths (the Newton step of the smooth system of that configuration). With
       jump_from = (l0_before, taut_before, factor_before), the predictor's stiffness matrix
       is the one whose Cholesky factor the solve that found `pose` carried out
       (`with_factor`), instead of the matrix formed again at `pose`.
    2. the samples not accepted, gathered in groups of EXTRA_GROUP: up to
       `newton_extra_iterations` more iterations, each sample stopping when accepted.
    3. those still not accepted, in groups of RESCUE_GROUP: the damped energy-decreasing FK
       from the previous pose (for a jump: the continuation along the straight path of the
       rest lengths, `_continuation`).

    A Newton result is accepted when it converged (residual under `newton_tol`, positive
    definite stiffness matrix) and no iterate left the trust region (`reach` within
    `branch_radius` of the previous pose); a damped one when it converged to a stable
    equilibrium within `branch_radius`. A sample none accepts is lost (NaN pose and tensions,
    not converged), with its reason and the distance of the nearest equilibrium found (nan:
    none). `rescued`: the samples that reached stage 3. A sample's result does not depend on
    the other samples of the batch."""
    tol = settings.solver.newton_tol
    radius = settings.solver.branch_radius
    previous = pose
    finite = jnp.all(jnp.isfinite(previous.position), axis=-1)
    if jump_from is None:
        first = newton_rows(
            robot,
            l0,
            k,
            pose,
            settings.solver.newton_iterations,
            tol,
            increment,
            with_factor=with_factor,
        )
    else:
        l0_before, taut_before, *factor_before = jump_from
        carried = factor_before[0] if factor_before else None
        first = newton_rows(
            robot,
            l0,
            k,
            pose,
            1 + settings.solver.newton_iterations,
            tol,
            frozen=taut_before,
            l0_before=None if carried is not None else l0_before,
            factor_before=carried,
            with_factor=with_factor,
        )
    solved, factor = first if with_factor else (first, None)
    accepted = _accepted(solved, radius)
    if settings.solver.newton_extra_iterations > 0:
        solved, accepted = jax.lax.cond(
            jnp.all(accepted | ~finite),
            lambda c: c,
            lambda c: _more_iterations(robot, l0, k, *c, previous, settings=settings),
            (solved, accepted),
        )
    n = l0.shape[0]
    group = min(RESCUE_GROUP, n)

    def rescue(carry):
        def body(c):
            out, ok, found, todo = c
            idx, take = _slots(todo, group)
            a, b = l0[take], k[take]
            p_prev = jax.tree_util.tree_map(lambda x: x[take], previous)
            if jump_from is None:
                d, stable = _damped_group(robot, a, b, p_prev, settings=settings)
                dist = jnp.linalg.norm(d.pose.position - p_prev.position, axis=-1)
                d_ok = d.converged & stable & (dist <= radius)
                d_found = jnp.where(d.converged, dist, jnp.nan)
            else:
                d, d_ok, d_found = _continuation(robot, jump_from[0][take], a, b, p_prev, settings)
                dist = jnp.linalg.norm(d.pose.position - p_prev.position, axis=-1)
            d = d._replace(reach=dist)  # from the previous pose, as the Newton stages

            def put(o, r):
                return o.at[idx].set(r, mode="drop")

            out = jax.tree_util.tree_map(put, out, d)
            return out, put(ok, d_ok), put(found, d_found), todo.at[idx].set(False, mode="drop")

        out, ok, found = carry
        c = jax.lax.while_loop(lambda c: jnp.any(c[3]), body, (out, ok, found, ~ok & finite))
        return c[:3]

    found = jnp.full(accepted.shape, jnp.nan)
    # a sample whose pose is already lost (not finite) is not retried at every period
    rescued = ~accepted & finite
    solved, accepted, found = jax.lax.cond(
        jnp.any(rescued), rescue, lambda c: c, (solved, accepted, found)
    )
    newly_lost = ~accepted & finite
    no_eq, fold = int(LossReason.NO_EQUILIBRIUM), int(LossReason.FOLD)
    reason = jnp.where(newly_lost, jnp.where(jnp.isnan(found), no_eq, fold), 0)
    out = _lose(solved, ~accepted), reason.astype(jnp.int64), found, rescued
    return (*out, factor) if with_factor else out


def _accepted(solved: FKSolution, radius):
    """A Newton result that converged without any iterate leaving the trust region."""
    return solved.converged & (solved.reach <= radius)


def _slots(todo, group: int):
    """The indices of up to `group` samples still to do (n: an empty slot, dropped when
    written back) and the indices to read them at (clamped)."""
    n = todo.shape[0]
    (idx,) = jnp.nonzero(todo, size=group, fill_value=n)
    return idx, jnp.minimum(idx, n - 1)


@functools.partial(jax.jit, static_argnames=("settings",))
def _more_iterations(robot, l0, k, solved, accepted, previous: Pose, settings):
    """Stage 2 of `_solve_batch`: the samples not accepted, gathered in groups of
    EXTRA_GROUP, get up to `settings.solver.newton_extra_iterations` more Newton iterations on rows,
    one at a time, each sample stopping when accepted (the work follows the number of samples
    that missed, not the batch size). The iterations are safeguarded (`safeguarded_rows`: a
    trust region of `_damped_max_step`, energy backtracking; a full Newton step where it is
    good, which is the plain iteration); a sample whose first iterations left the trust
    region starts them again from the previous pose. Returns (solved, accepted)."""
    tol, radius = settings.solver.newton_tol, settings.solver.branch_radius
    n = l0.shape[0]
    group = min(EXTRA_GROUP, n)
    finite = jnp.all(jnp.isfinite(previous.position), axis=-1)

    max_step = _damped_max_step(settings)

    def body(c):
        out, ok, todo = c
        idx, take = _slots(todo, group)
        a, b = l0[take], k[take]
        p_prev = jax.tree_util.tree_map(lambda x: x[take], previous)
        sub = jax.tree_util.tree_map(lambda x: x[take], out)
        # a Newton path that left the trust region starts again from the previous pose
        wandered = ~(sub.reach <= radius)
        sub = sub._replace(
            pose=Pose(*(_select(wandered, x, y) for x, y in zip(p_prev, sub.pose, strict=True))),
            reach=jnp.where(wandered, 0.0, sub.reach),
        )

        empty = idx == n

        def iterate(cs):
            sub, sub_ok, i = cs
            redo = safeguarded_rows(robot, a, b, sub, tol, max_step, MAX_ROTATION, p_prev.position)
            sub = jax.tree_util.tree_map(lambda x, y: _select(sub_ok, y, x), redo, sub)
            return sub, _accepted(sub, radius), i + 1

        def missing(cs):
            _, sub_ok, i = cs
            return (i < settings.solver.newton_extra_iterations) & jnp.any(~sub_ok & ~empty)

        sub, sub_ok, _ = jax.lax.while_loop(
            missing, iterate, (sub, jnp.zeros(group, bool), jnp.asarray(0))
        )

        def put(o, r):
            return o.at[idx].set(r, mode="drop")

        out = jax.tree_util.tree_map(put, out, sub)
        return out, put(ok, sub_ok), todo.at[idx].set(False, mode="drop")

    out, ok, _ = jax.lax.while_loop(
        lambda c: jnp.any(c[2]), body, (solved, accepted, ~accepted & finite)
    )
    return out, ok


def _without_matrix(solved: FKSolution) -> FKSolution:
    """A vmapped solve's `FKSolution` shaped as `newton_rows`' (no stiffness matrix at the
    end pose), so that the two can be merged sample by sample."""
    return solved._replace(terms=solved.terms._replace(hessian=None))


def _lose(solved: FKSolution, lost) -> FKSolution:
    """The samples `lost` (S,) get a NaN pose and NaN tensions and are not converged: a lost
    sample is never continued on a silently different branch."""
    nan = jnp.nan
    pose = Pose(
        _select(lost, jnp.full_like(solved.pose.position, nan), solved.pose.position),
        _select(lost, jnp.full_like(solved.pose.rotation, nan), solved.pose.rotation),
    )
    terms = solved.terms._replace(
        tensions=_select(lost, jnp.full_like(solved.terms.tensions, nan), solved.terms.tensions)
    )
    return solved._replace(pose=pose, terms=terms, converged=solved.converged & ~lost)


def real_length_jumps(model: MeasurementErrorModel) -> bool:
    """Whether the real rest length jumps at measurements: a fresh error at the encoder."""
    return model.distribution != "none" and model.mode == "fresh" and model.location == "encoder"


def _select(mask, a, b):
    """where(mask, a, b) with mask (S,) broadcast over the trailing axes of a, b (S, ...)."""
    return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)


def _rest_lengths(model, state: SimState, order, u, s, error):
    l0_state = actuator_rest_length(state.l0, state.velocity, order, u, s)
    return _real_rest_length(model, l0_state, error)


def _event_function(robot, pose: Pose, l0_real):
    return cable_vectors(robot, pose)[1] - l0_real


def _locate(robot, model, settings, params, state, order, u, error, s_a, s_b, pose_a, g_a, g_b):
    """Safeguarded secant (Illinois) on g_i(s) = rho_i(X(s)) - l0_i(s) for every cable, in
    [s_a, s_b]; X(s) is the equilibrium at time s warm-started at the start of the bracket."""
    n_iter = 40

    def fk_at(s):  # s (m,) per cable -> g (m,) cable i evaluated at s_i
        def one(si, i):
            l0_real = _rest_lengths(model, state, order, u, si, error)
            n_iter = settings.solver.newton_iterations + settings.solver.newton_extra_iterations
            fk = _newton_fixed(robot, l0_real, params.stiffness, pose_a, n_iter, 0.0)
            return _event_function(robot, fk.pose, l0_real)[i]

        return jax.vmap(one)(s, jnp.arange(s.shape[0]))

    def body(_, c):
        a, b, fa, fb, side = c
        s = jnp.clip(b - fb * (b - a) / jnp.where(fb != fa, fb - fa, 1.0), a, b)
        fs = fk_at(s)
        same_a = jnp.sign(fs) == jnp.sign(fa)
        a_n = jnp.where(same_a, s, a)
        fa_n = jnp.where(same_a, fs, jnp.where(side == -1, fa * 0.5, fa))
        b_n = jnp.where(same_a, b, s)
        fb_n = jnp.where(same_a, jnp.where(side == 1, fb * 0.5, fb), fs)
        side_n = jnp.where(same_a, 1, -1).astype(side.dtype)
        a_n = jnp.where(fs == 0, s, a_n)
        b_n = jnp.where(fs == 0, s, b_n)
        return a_n, b_n, fa_n, fb_n, side_n

    m = g_a.shape[0]
    a0 = jnp.full((m,), s_a)
    b0 = jnp.full((m,), s_b)
    a, b, fa, fb, _ = jax.lax.fori_loop(
        0, n_iter, body, (a0, b0, g_a, g_b, jnp.zeros((m,), jnp.int64))
    )
    return jnp.where(jnp.abs(fa) < jnp.abs(fb), a, b)


def _start_conditions(robot, schedule, params: SampleParams, model, settings, perturbed):
    """One sample's start pose (desired, or moved by its offset), actuator rest lengths, first
    measurement error, real rest lengths, and whether the start is admissible."""
    pose0 = Pose(schedule.desired_position[0], schedule.desired_rotation[0])
    l0_state = schedule.initial_l0
    admissible = jnp.asarray(True)
    if perturbed:
        pose0 = apply_increment(pose0, params.initial_offset)
        # no LAPACK kernel in the simulator's programs (see `cdpr_jax.physics.tension`)
        sol = optimal_tensions(
            robot, pose0, settings.laws.tau_min, settings.laws.tau_max, linalg="unrolled"
        )
        l0_state = rest_length_command(robot, pose0, sol.tensions, schedule.stiffness_assumed)
        admissible = sol.feasible
    m = l0_state.shape[0]
    e0 = measurement_error(model, params.error_key, 0, m)
    return pose0, l0_state, e0, _real_rest_length(model, l0_state, e0), admissible


def _start_state(position, rotation, taut, lengths, l0_state, e0, factor):
    """The state at t = 0: actuators at rest on l0_state, the platform at the equilibrium."""
    zeros = jnp.zeros_like(l0_state)
    increment = jnp.zeros(position.shape[:-1] + (6,))
    return SimState(
        position, rotation, l0_state, zeros, l0_state, zeros, taut, increment, e0, lengths, factor
    )


def _start_factor(robot, model, l0_real, stiffness, position, rotation):
    """The stiffness matrix's factor a batch starts with (leading sample axis): at the start
    equilibrium where the real rest lengths jump (the first jump's predictor), else zeros."""
    if not real_length_jumps(model):
        return jnp.zeros(position.shape[:-1] + (21,))
    return factor_at(robot, l0_real, stiffness, Pose(position, rotation))


def init_state(
    robot: Robot,
    schedule: CommandSchedule,
    params: SampleParams,
    model,
    settings: ControllerSettings,
    perturbed: bool = False,
):
    """State at t = 0 of one sample, and whether its start is admissible.

    The actuators are at rest on the initial rest lengths and the platform in the equilibrium
    they give with the real stiffness (damped FK from the desired initial pose). `perturbed`
    (static): the platform starts off the trajectory, at the desired initial pose moved by
    `params.initial_offset`, with the rest lengths the high level would command there
    (`InitialPoseErrorModel`); admissible is False when no admissible tensions exist at that
    pose (outside the static workspace). `init_batch` is the batched form the simulators use."""
    pose0, l0_state, e0, l0_real, admissible = _start_conditions(
        robot, schedule, params, model, settings, perturbed
    )
    eq = solve_equilibrium(
        robot, l0_real, pose0, params.stiffness, tol=settings.solver.newton_tol, rtol=0.0
    )
    factor = _start_factor(
        robot, model, l0_real[None], params.stiffness[None], eq.position[None], eq.rotation[None]
    )[0]
    state = _start_state(eq.position, eq.rotation, eq.taut, eq.lengths, l0_state, e0, factor)
    return state, admissible


# Plain Newton iterations `init_batch` tries first for the start equilibria.
INIT_NEWTON = 4


def init_batch(
    robot: Robot,
    schedule: CommandSchedule,
    params: SampleParams,
    model,
    settings: ControllerSettings,
    perturbed: bool = False,
):
    """`init_state` for a batch (leading sample axis of `params`), at a fraction of its cost.

    The start equilibrium is first sought by INIT_NEWTON plain Newton iterations from the
    start pose (`newton_rows`). A sample keeps that result where it converged with a positive
    definite stiffness matrix at every iterate (a stable equilibrium: an iterate where it is
    not would stop the iteration) within the trust region of the damped FK's first step (a
    quarter of the shortest cable at the start pose, 0.5 rad): the damped FK of `init_state`
    takes the same Newton steps there and reaches the same equilibrium, to round-off. The
    other samples, if any, get the damped FK (a batch-level `lax.cond`)."""
    pose0, l0_state, e0, l0_real, admissible = jax.vmap(
        lambda p: _start_conditions(robot, schedule, p, model, settings, perturbed)
    )(params)
    tol = settings.solver.newton_tol
    fk = newton_rows(robot, l0_real, params.stiffness, pose0, INIT_NEWTON, tol)
    pose, terms, conv = fk.pose, fk.terms, fk.converged
    reach = jax.vmap(lambda p: default_max_translation(robot, p))(pose0)
    moved = jnp.linalg.norm(pose.position - pose0.position, axis=-1)
    turned = jax.vmap(_angle_between)(pose0.rotation, pose.rotation)
    fast = conv & (moved <= reach) & (turned <= MAX_ROTATION)
    found = (pose.position, pose.rotation, terms.taut, terms.lengths)

    def damped(found):
        ref, _ = jax.vmap(lambda p: init_state(robot, schedule, p, model, settings, perturbed))(
            params
        )
        slow = (ref.position, ref.rotation, ref.taut, ref.lengths)
        return tuple(_select(fast, x, y) for x, y in zip(found, slow, strict=True))

    found = jax.lax.cond(jnp.all(fast), lambda f: f, damped, found)
    factor = _start_factor(robot, model, l0_real, params.stiffness, found[0], found[1])
    return _start_state(*found, l0_state, e0, factor), admissible


def _increment(before: Pose, after: Pose):
    """(dp, dtheta) with after ~ (p + dp, exp([dtheta]x) R): the motion of one solve, for the
    predictor (a warm start only: dtheta from the skew part of the relative rotation, exact
    to O(theta^3), which is cheaper than the logarithm); zero where it is not finite (a lost
    sample), so that a predictor never starts from NaN."""
    a, b = after.rotation, before.rotation

    def rel(i, j):  # (a b^T)[i, j], elementwise (no 3 x 3 product under vmap)
        return a[i, 0] * b[j, 0] + a[i, 1] * b[j, 1] + a[i, 2] * b[j, 2]

    dtheta = 0.5 * jnp.stack([rel(2, 1) - rel(1, 2), rel(0, 2) - rel(2, 0), rel(1, 0) - rel(0, 1)])
    dx = jnp.concatenate([after.position - before.position, dtheta])
    return jnp.where(jnp.all(jnp.isfinite(dx)), dx, 0.0)


def _angle_between(rd, r):
    """Rotation angle of rd^T r, from elementwise products only (no 3x3 product), as one
    arctangent of its half-angle sine and cosine: sin(theta / 2) = |rd^T r - I|_F / (2 sqrt(2))
    = |r - rd|_F / (2 sqrt(2)), accurate for small angles, and cos^2(theta / 2) =
    (1 + trace(rd^T r)) / 4 = (1 + sum(rd * r)) / 4, accurate for large ones."""
    sin_half = jnp.linalg.norm(r - rd) / (2.0 * jnp.sqrt(2.0))
    cos_half = jnp.sqrt(jnp.maximum((1.0 + jnp.sum(rd * r)) / 4.0, 0.0))
    return 2.0 * jnp.arctan2(sin_half, cos_half)


def step(
    robot: Robot,
    schedule: CommandSchedule,
    settings: ControllerSettings,
    model: MeasurementErrorModel,
    thresholds: FlagThresholds,
    params: SampleParams,
    state: SimState,
    l,
) -> tuple[SimState, StepOutput]:
    """Advance a batch of samples (leading axis) over inner period l: [l dt2, (l+1) dt2].

    The period in its order: the measurement errors (`_measure`), the inner law's orders
    (`_orders`), the equilibrium after a jump of the real rest lengths at the start
    (`_jump`, where the error model makes them jump), the FK solves and configuration
    changes of the period (`_substeps`), and the state at its end with the outputs
    (`_outputs`)."""
    u = jnp.full((robot.n_cables,), settings.actuator.time_constant)
    error = _measure(model, settings, params, state, l)
    orders = _orders(schedule, settings, model, params, state, error, u, l)
    log = _PeriodLog.empty(state.l0.shape)
    start, l0_before, log = _jump(robot, settings, model, params, state, orders, log, l)
    solved, log = _substeps(robot, settings, model, params, state, start, orders, u, log, l)
    return _outputs(
        schedule, settings, thresholds, state, start, l0_before, orders, solved, log, u, l
    )


def _measure(model: MeasurementErrorModel, settings, params: SampleParams, state: SimState, l):
    """The measurement errors (S, m) m of period l. The error of a measurement is drawn when
    the measurement is taken (measurement index k = l // ratio when `measure_every` is
    "outer", l when "inner") and held until the next one: the same value as drawing it again
    at every period (the draw depends on the measurement index only), without a PRNG call
    per period."""
    ratio, m = settings.timing.ratio, state.l0.shape[-1]
    outer = settings.laws.measure_every == "outer"
    j = l // ratio if outer else l

    def draw(keys):
        return jax.vmap(lambda key: measurement_error(model, key, j, m))(keys)

    if model.distribution == "none" or model.mode == "bias":
        return state.error  # zero, or the bias drawn at t = 0
    if outer:
        return jax.lax.cond((l % ratio) == 0, draw, lambda _: state.error, params.error_key)
    return draw(params.error_key)


class _Orders(NamedTuple):
    """The inner law's work in one period, per sample (S, m)."""

    order: jnp.ndarray  # m/s, the velocity order held over the period
    error: jnp.ndarray  # m, the measurement error in force
    l0m: jnp.ndarray  # m, the measured rest length the law used
    vm: jnp.ndarray  # m/s, the measured velocity the law used
    l0_start: jnp.ndarray  # m, the real rest lengths at the start of the period


def _orders(schedule, settings, model, params: SampleParams, state: SimState, error, u, l):
    """The velocity orders of period l (`_Orders`): the law object `params.law` (per sample)
    on its `LawInputs`, the order clipped to the velocity limit. With `measure_every`
    "outer" the measurement of the first period of each high-level period is held over the
    others."""
    dt1, dt2, ratio = settings.timing.dt1, settings.timing.dt2, settings.timing.ratio
    k = l // ratio
    new_cmd = (l % ratio) == 0
    t = l * dt2
    l0c = schedule.l0c[k]
    end = schedule.target_time[k] if settings.laws.target == "target_time" else (k + 1) * dt1

    def one(p: SampleParams, s: SimState, e):
        l0m_now = measured_rest_length(model, s.l0, e)
        if settings.laws.measure_every == "outer":
            l0m = jnp.where(new_cmd, l0m_now, s.l0m_held)
            vm = jnp.where(new_cmd, s.velocity, s.vm_held)
            t_meas = k * dt1
        else:
            l0m, vm, t_meas = l0m_now, s.velocity, t
        order = p.law.order(LawInputs(l0c, l0m, vm, u, t, t_meas, end))
        return clip_order(order, schedule.velocity_limit), l0m, vm

    order, l0m, vm = jax.vmap(one)(params, state, error)
    l0_start = jax.vmap(lambda s, o, e: _rest_lengths(model, s, o, u, 0.0, e))(state, order, error)
    return _Orders(order, error, l0m, vm, l0_start)


class _PeriodLog(NamedTuple):
    """What the FK solves of one period gather, per sample (S,) and per cable (S, m)."""

    event_time: jnp.ndarray  # (S, m) s, first configuration change (nan: none)
    event_direction: jnp.ndarray  # (S, m) int: +1 slack->taut, -1 taut->slack, 0 none
    slack_time: jnp.ndarray  # (S, m) s spent slack
    converged: jnp.ndarray  # (S,) bool: every solve converged
    loss_reason: jnp.ndarray  # (S,) int (see LOSS_REASONS; 0: not lost)
    loss_distance: jnp.ndarray  # (S,) m, nearest equilibrium found where lost (nan: none)
    rescued: jnp.ndarray  # (S,) bool: some solve left the fast path

    @classmethod
    def empty(cls, shape):
        n = shape[:1]
        return cls(
            jnp.full(shape, jnp.nan),
            jnp.zeros(shape, jnp.int64),
            jnp.zeros(shape),
            jnp.ones(n, bool),
            jnp.zeros(n, jnp.int64),
            jnp.full(n, jnp.nan),
            jnp.zeros(n, bool),
        )

    def solved(self, converged, reason, found, rescued) -> _PeriodLog:
        """The log after one FK solve of the batch (`_solve_batch`'s outputs)."""
        return self._replace(
            converged=self.converged & converged,
            loss_reason=jnp.maximum(self.loss_reason, reason),
            loss_distance=jnp.where(reason > 0, found, self.loss_distance),
            rescued=self.rescued | rescued,
        )


def _jump(robot, settings, model, params: SampleParams, state: SimState, orders, log, l):
    """The state the period's solves start from, the real rest lengths before the jump at its
    start, and the log.

    A fresh error between encoder and cable moves the real rest length at every measurement:
    the quasi-static platform jumps with it at t. The equilibrium after the jump is solved
    first, so that the period starts (and its replay record starts) from a consistent state;
    configuration changes of the jump are events at t. Where nothing jumps, the period starts
    from `state` (with the cable lengths where the last period ended)."""
    l0_start = orders.l0_start
    if not real_length_jumps(model):
        return state, l0_start, log
    t = l * settings.timing.dt2
    pose = Pose(state.position, state.rotation)
    l0_before = jax.vmap(lambda s, e: _real_rest_length(model, s, e))(state.l0, state.error)
    jumped_fk, reason, found, rescued = _solve_batch(
        robot,
        l0_start,
        params.stiffness,
        pose,
        settings,
        jump_from=(l0_before, state.taut, state.factor),
    )
    terms = jumped_fk.terms
    log = log.solved(jumped_fk.converged, reason, found, rescued)
    jump = terms.taut != state.taut
    log = log._replace(
        event_time=jnp.where(jump, t, log.event_time),
        event_direction=jnp.where(jump, jnp.where(terms.taut, 1, -1), log.event_direction),
    )
    start = state._replace(
        position=jumped_fk.pose.position,
        rotation=jumped_fk.pose.rotation,
        taut=terms.taut,
        lengths=terms.lengths,
    )
    return start, l0_before, log


class _Solved(NamedTuple):
    """The last FK solve of a period and what the next period's predictor needs."""

    pose: Pose
    terms: Any  # StaticTerms at the end pose
    residual: jnp.ndarray  # (S,) N
    condition: jnp.ndarray  # (S,)
    l0_real: jnp.ndarray  # (S, m) m real rest lengths at the end of the period
    increment: jnp.ndarray  # (S, 6) motion of the last solve
    factor: jnp.ndarray  # (S, 21) its last iteration's Cholesky factor (SimState.factor)


def _substeps(robot, settings, model, params: SampleParams, state, start, orders, u, log, l):
    """The `substeps` FK solves of the period from `start` and the configuration changes
    between them: each change located in time (`_locate`, or the linear interpolation of the
    event function g = rho - l0 when `locate_events` is False), the time each cable spends
    slack. Returns (`_Solved` at the period's end, log)."""
    t = l * settings.timing.dt2
    order, error = orders.order, orders.error
    n_sub = settings.solver.substeps
    h = settings.timing.dt2 / n_sub
    k_real = params.stiffness
    pose = Pose(start.position, start.rotation)
    taut_prev, g_prev = start.taut, start.lengths - orders.l0_start
    increment = state.increment
    for sub in range(n_sub):
        s_a, s_b = sub * h, (sub + 1) * h
        l0_real = jax.vmap(lambda s, o, e: _rest_lengths(model, s, o, u, s_b, e))(
            state, order, error
        )
        pose_a = pose
        # warm start: the previous pose moved by the increment of the last solve (a secant
        # predictor). Near-singular stiffness (a soft rotation mode of a light platform) makes
        # the plain Newton step from the previous pose overshoot by metres; from the
        # predicted pose the residual is O(dt^2) and two iterations reach round-off. Where
        # the rest lengths jumped at the period's start, `start` is the equilibrium after
        # the jump and the increment that of the last period's own solve (from its
        # equilibrium after its jump to its end), so the jump is not predicted twice; without
        # the predictor, one Newton iteration missed `newton_tol` in 92 % of the period solves
        # of the main job's reading over the 60 s circle (docs/performance.md).
        # where the rest lengths jump, the last solve's factor goes on to the next jump
        carry = real_length_jumps(model) and sub == n_sub - 1
        fk, reason, found, rescued_sub, *factor = _solve_batch(
            robot, l0_real, k_real, pose, settings, increment=increment, with_factor=carry
        )
        pose, terms = fk.pose, fk.terms
        log = log.solved(fk.converged, reason, found, rescued_sub)
        increment = jax.vmap(_increment)(pose_a, pose)
        g = terms.lengths - l0_real  # the event function at the end of the sub-interval
        changed = terms.taut != taut_prev
        if settings.solver.locate_events:

            def locate(args):
                g_prev, g = args
                return jax.vmap(
                    lambda p, s, o, e, pa, ga, gb: _locate(
                        robot, model, settings, p, s, o, u, e, s_a, s_b, pa, ga, gb
                    )
                )(params, state, order, error, pose_a, g_prev, g)

            s_ev = jax.lax.cond(
                jnp.any(changed), locate, lambda a: jnp.full(a[0].shape, s_b), (g_prev, g)
            )
        else:
            s_ev = s_a + (s_b - s_a) * g_prev / jnp.where(g_prev != g, g_prev - g, 1.0)
            s_ev = jnp.clip(s_ev, s_a, s_b)
        first = changed & jnp.isnan(log.event_time)
        slack_here = jnp.where(
            changed, jnp.where(terms.taut, s_ev - s_a, s_b - s_ev), jnp.where(terms.taut, 0.0, h)
        )
        log = log._replace(
            event_time=jnp.where(first, t + s_ev, log.event_time),
            event_direction=jnp.where(first, jnp.where(terms.taut, 1, -1), log.event_direction),
            slack_time=log.slack_time + slack_here,
        )
        taut_prev, g_prev = terms.taut, g
    factor = factor[0] if factor else state.factor
    return _Solved(pose, terms, fk.residual, fk.condition, l0_real, increment, factor), log


def _outputs(
    schedule,
    settings,
    thresholds: FlagThresholds,
    state: SimState,
    start: SimState,
    l0_before,
    orders: _Orders,
    solved: _Solved,
    log: _PeriodLog,
    u,
    l,
) -> tuple[SimState, StepOutput]:
    """The state at the end of period l (the actuators by their closed form over dt2) and the
    period's outputs: errors against the desired pose, tension deviations from the optimal
    tensions, and the flags."""
    pose, terms, l0_real = solved.pose, solved.terms, solved.l0_real
    order = orders.order
    pd = schedule.desired_position[l + 1]
    rd = schedule.desired_rotation[l + 1]
    tau_opt = schedule.optimal_tension[l + 1]
    pos_err = jnp.linalg.norm(pose.position - pd[None, :], axis=-1)
    ori_err = jax.vmap(lambda r: _angle_between(rd, r))(pose.rotation)
    dev = jnp.abs(terms.tensions - tau_opt[None, :])
    pct = jnp.where(
        tau_opt[None, :] > 0, 100.0 * dev / jnp.where(tau_opt > 0, tau_opt, 1.0)[None, :], jnp.nan
    )
    gap = l0_real - terms.lengths
    near = jnp.any(
        jnp.where(
            terms.taut,
            terms.tensions < thresholds.near_slack_tension,
            gap < thresholds.near_slack_gap,
        ),
        axis=-1,
    )
    any_change = jnp.any(~jnp.isnan(log.event_time), axis=-1)
    flags = (
        jnp.where(any_change, int(Flag.CC_CHANGE), 0)
        | jnp.where(near, int(Flag.NEAR_SLACK), 0)
        | jnp.where(log.converged, 0, int(Flag.NOT_CONVERGED))
        | jnp.where(solved.condition > thresholds.condition, int(Flag.ILL_CONDITIONED), 0)
    )
    dt2 = settings.timing.dt2
    l0_end = actuator_rest_length(state.l0, state.velocity, order, u[None, :], dt2)
    v_end = actuator_velocity(state.velocity, order, u[None, :], dt2)
    new_state = SimState(
        pose.position,
        pose.rotation,
        l0_end,
        v_end,
        orders.l0m,
        orders.vm,
        terms.taut,
        solved.increment,
        orders.error,
        # the lengths at a lost (NaN) pose are NaN, as an inverse kinematics there would give
        _select(jnp.all(jnp.isfinite(pose.position), axis=-1), terms.lengths, jnp.nan),
        solved.factor,
    )
    out = StepOutput(
        position=pose.position,
        rotation=pose.rotation,
        tensions=terms.tensions,
        taut=terms.taut,
        l0=l0_real,
        l0_start=orders.l0_start,
        l0c=jnp.broadcast_to(schedule.l0c[l // settings.timing.ratio], l0_real.shape),
        order=order,
        residual=solved.residual,
        converged=log.converged,
        condition=solved.condition,
        event_time=log.event_time,
        event_direction=log.event_direction,
        slack_time=log.slack_time,
        position_error=pos_err,
        orientation_error=ori_err,
        tension_deviation=dev,
        tension_deviation_pct=pct,
        flags=flags,
        start=start,
        loss_reason=log.loss_reason,
        loss_distance=log.loss_distance,
        rescued=log.rescued,
        before=state,
        l0_before=l0_before,
    )
    return new_state, out
