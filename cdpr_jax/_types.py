"""The NamedTuples that several parts of the engine share: the per-sample parameters, the FK
solution of a batch, the per-sample state at the start of an inner period, and the
per-sample results of a period.

They are pytrees (JAX traces them field by field) and carry a leading sample axis in a
batch. A tuple that one module uses alone stays in that module.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from cdpr_jax.physics.kinematics import Pose
from cdpr_jax.physics.statics import StaticTerms

__all__ = ["FKSolution", "SampleParams", "SimState", "StepOutput"]


class SampleParams(NamedTuple):
    """Per-sample traced parameters (leading sample axis in a batch).

    stiffness (m,) N/m real cable stiffness; error_key: PRNG key of the measurement errors;
    law: the inner law (an `InnerLaw` of `cdpr_jax.control.laws`, the class that
    `settings.laws.law` names) whose fields, its gains, are the sample's (leading sample axis
    in a batch); initial_offset (6,): offset (dp m, dtheta rad) of the start pose (see
    `InitialPoseErrorModel`; used only when `init_state` is told the start is perturbed).
    """

    stiffness: jnp.ndarray
    error_key: jnp.ndarray
    law: Any  # an `InnerLaw` (a pytree of the gains)
    initial_offset: jnp.ndarray


class FKSolution(NamedTuple):
    """An FK result (one sample, or a batch with a leading sample axis).

    pose: the pose reached; terms: the `StaticTerms` there (hessian None where the end
    pose's stiffness matrix is never formed: `newton_rows`, the engine's batch solves);
    residual: the residual norm N; converged: the residual is under the tolerance, the
    stiffness matrix of the last iterate is positive definite and the pose is finite;
    condition: the condition estimate of that matrix (inf where it is not positive definite);
    reach: m, the largest distance of an iterate's position from the origin of the solve (the
    previous pose), which tells a Newton path that left the trust region.
    """

    pose: Pose
    terms: StaticTerms
    residual: jnp.ndarray
    converged: jnp.ndarray
    condition: jnp.ndarray
    reach: jnp.ndarray


class SimState(NamedTuple):
    """Per-sample state at the start of an inner period."""

    position: jnp.ndarray  # (3,) m
    rotation: jnp.ndarray  # (3, 3)
    l0: jnp.ndarray  # (m,) m actuator state (real l0, or encoder reading: see location)
    velocity: jnp.ndarray  # (m,) m/s actuator velocity
    l0m_held: jnp.ndarray  # (m,) m measurement held over the high-level period
    vm_held: jnp.ndarray  # (m,) m/s
    taut: jnp.ndarray  # (m,) bool cable configuration
    increment: jnp.ndarray  # (6,) (dp m, dtheta rad) of the last FK solve: the predictor
    error: jnp.ndarray  # (m,) m measurement error of the last measurement (held until the next)
    # (m,) m cable lengths rho at the pose: the event function's rho at the start of the next
    # period, carried so that a period does not start with an inverse kinematics
    lengths: jnp.ndarray
    # (21,) the lower Cholesky factor (row by row) of the stiffness matrix of the last Newton
    # iteration of the first pass of the solve that reached the pose, where the real rest
    # lengths jump at measurements: the next jump's tangent predictor reuses it instead of
    # forming the matrix again. For the rare sample a later stage settled (extra iterations,
    # rescue) it is that of the first pass, a poorer predictor; the result after the jump is
    # still accepted by the same tests. Zeros, and unused, for the readings where nothing jumps.
    factor: jnp.ndarray


class StepOutput(NamedTuple):
    """Per-sample results of one inner period (state at its end unless stated)."""

    position: jnp.ndarray
    rotation: jnp.ndarray
    tensions: jnp.ndarray  # (m,) N
    taut: jnp.ndarray  # (m,) bool
    l0: jnp.ndarray  # (m,) m real rest length at the end
    l0_start: jnp.ndarray  # (m,) m real rest length at the start
    l0c: jnp.ndarray  # (m,) m command in force
    order: jnp.ndarray  # (m,) m/s order held over the period
    residual: jnp.ndarray  # N
    converged: jnp.ndarray  # bool
    condition: jnp.ndarray  # stiffness-matrix condition estimate
    event_time: jnp.ndarray  # (m,) s, first configuration change of each cable (nan: none)
    event_direction: jnp.ndarray  # (m,) int: +1 slack->taut, -1 taut->slack, 0 none
    slack_time: jnp.ndarray  # (m,) s each cable spent slack in the period
    position_error: jnp.ndarray  # m
    orientation_error: jnp.ndarray  # rad
    tension_deviation: jnp.ndarray  # (m,) N, |tau - tau_opt|
    tension_deviation_pct: jnp.ndarray  # (m,) %, relative to tau_opt (nan where tau_opt = 0)
    flags: jnp.ndarray  # int bit set of `certify.Flag`
    start: SimState  # the state at the start (for replay records)
    # why the sample was lost in this period (a `LossReason` code: 0 when it was not), and
    # the distance m from the previous pose of the nearest equilibrium found (nan: none)
    loss_reason: jnp.ndarray
    loss_distance: jnp.ndarray
    rescued: jnp.ndarray  # bool: some FK solve of the period left the fast path (the rescue)
    # before the jump of the real rest lengths at the start of the period (where a continuation
    # record starts; where nothing jumps, l0_before is l0_start and `before` is `start` but
    # for the pose of the last period's end): the real rest lengths (m,) m, and the state
    before: SimState
    l0_before: jnp.ndarray
