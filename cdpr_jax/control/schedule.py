"""The high-level loop, computed once per trajectory: it does not depend on the sample.

At every k dt1 the high level takes the desired pose at (k + look_ahead) dt1, the exact
minimum-norm tensions there (with tau_min <= tau <= tau_max) and sends the rest-length
command l0c_k = rho(Xd) - tau / K_assumed. The schedule also holds, at every inner instant
l dt2, the desired pose and the optimal tensions there: the references of the error metrics.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cdpr_jax.physics.kinematics import Pose
from cdpr_jax.physics.robot import Robot, check_stiffness
from cdpr_jax.physics.tension import TensionSolution, optimal_tensions, rest_length_command
from cdpr_jax.settings import ControllerSettings

__all__ = ["CommandSchedule", "command_schedule", "tensions_along", "WorkspaceError"]


class WorkspaceError(ValueError):
    """The trajectory leaves the static workspace (no admissible tensions at some pose)."""


class CommandSchedule(NamedTuple):
    """Sample-independent arrays of one trajectory (SI units).

    l0c (K, m) m: command of high-level period k. target_time (K,) s: pose time it aims at.
    desired_position (L+1, 3) m, desired_rotation (L+1, 3, 3): desired pose at l dt2.
    optimal_tension (L+1, m) N: optimal tensions at the desired pose at l dt2.
    initial_l0 (m,) m: rest lengths at t = 0 (the robot at rest in its optimal tensions).
    stiffness_assumed (m,) N/m: the stiffness the high level assumes in its commands.
    velocity_limit (m,) m/s: the bound on |order| of each actuator (inf: none), from
    `ActuatorOptions.velocity_limit`; an array here, so that it may be traced (tuned).
    """

    l0c: jnp.ndarray
    target_time: jnp.ndarray
    desired_position: jnp.ndarray
    desired_rotation: jnp.ndarray
    optimal_tension: jnp.ndarray
    initial_l0: jnp.ndarray
    stiffness_assumed: jnp.ndarray
    velocity_limit: jnp.ndarray


@jax.jit
def _tensions_jit(robot, positions, rotations, tau_min, tau_max):
    return jax.vmap(lambda p, r: optimal_tensions(robot, Pose(p, r), tau_min, tau_max))(
        positions, rotations
    )


#: Poses per call of the tension program. Every caller (the schedule's two time grids, the
#: workspace and start-pose checks of a config, the tuning's active sets) goes through the
#: same compiled program, whatever its number of poses: a first run compiled it four times
#: (about 1.2 s each on a 2-core CPU); the results are the same floats (docs/performance.md).
TENSION_CHUNK = 512


def tensions_along(robot: Robot, positions, rotations, tau_min, tau_max) -> TensionSolution:
    """`optimal_tensions` at each pose (positions (n, 3) m, rotations (n, 3, 3)), n >= 1, in
    [tau_min, tau_max] N: a `TensionSolution` of (n, ...) NumPy arrays. Computed
    TENSION_CHUNK poses at a time (the last chunk filled up with its last pose) by one
    compiled program."""
    positions, rotations = np.asarray(positions, float), np.asarray(rotations, float)
    n = positions.shape[0]
    if n < 1:
        raise ValueError("tensions_along: needs at least one pose")
    fill = -n % TENSION_CHUNK
    if fill:
        positions = np.concatenate([positions, np.repeat(positions[-1:], fill, axis=0)])
        rotations = np.concatenate([rotations, np.repeat(rotations[-1:], fill, axis=0)])
    lo, hi = jnp.asarray(float(tau_min)), jnp.asarray(float(tau_max))
    parts = [
        _tensions_jit(
            robot,
            jnp.asarray(positions[i : i + TENSION_CHUNK]),
            jnp.asarray(rotations[i : i + TENSION_CHUNK]),
            lo,
            hi,
        )
        for i in range(0, n + fill, TENSION_CHUNK)
    ]
    fields = zip(*parts, strict=True)
    return TensionSolution(*(np.concatenate(f)[:n] for f in fields))


def command_schedule(
    robot: Robot, trajectory, settings: ControllerSettings, stiffness_assumed=None
) -> CommandSchedule:
    """Compute the high-level commands and the references of one trajectory.

    stiffness_assumed: N/m, scalar or (m,): the stiffness the commands assume (default: the
    robot's); ValueError unless finite and positive. Raises WorkspaceError when the tensions
    are infeasible at a pose of the trajectory.
    """
    if stiffness_assumed is not None:
        check_stiffness("stiffness_assumed", stiffness_assumed, robot.n_cables)
    k_assumed = robot.stiffness if stiffness_assumed is None else jnp.asarray(stiffness_assumed)
    n_outer, n_inner = settings.timing.n_outer, settings.timing.n_inner
    t_inner = np.arange(n_inner + 1) * settings.timing.dt2
    t_target = (np.arange(n_outer) + settings.laws.look_ahead) * settings.timing.dt1
    pos_i, rot_i = trajectory.position(t_inner), trajectory.rotation(t_inner)
    pos_t, rot_t = trajectory.position(t_target), trajectory.rotation(t_target)
    sol_i = tensions_along(robot, pos_i, rot_i, settings.laws.tau_min, settings.laws.tau_max)
    sol_t = tensions_along(robot, pos_t, rot_t, settings.laws.tau_min, settings.laws.tau_max)
    tau_min, tau_max = settings.laws.tau_min, settings.laws.tau_max
    for sol, times in ((sol_i, t_inner), (sol_t, t_target)):
        bad = ~np.asarray(sol.feasible)
        if bad.any():
            i = int(np.argmax(bad))
            where = np.round(_at(trajectory, times[i]), 6).tolist()
            raise WorkspaceError(
                f"trajectory: no admissible tensions in [{tau_min}, {tau_max}]"
                f" N at t = {times[i]:.6g} s, position {where} m"
                " (the pose is outside the static workspace)"
            )
    l0c = jax.vmap(lambda p, r, t: rest_length_command(robot, Pose(p, r), t, k_assumed))(
        jnp.asarray(pos_t), jnp.asarray(rot_t), sol_t.tensions
    )
    initial_l0 = rest_length_command(
        robot, Pose(jnp.asarray(pos_i[0]), jnp.asarray(rot_i[0])), sol_i.tensions[0], k_assumed
    )
    return CommandSchedule(
        l0c=l0c,
        target_time=jnp.asarray(t_target),
        desired_position=jnp.asarray(pos_i),
        desired_rotation=jnp.asarray(rot_i),
        optimal_tension=jnp.asarray(sol_i.tensions),
        initial_l0=initial_l0,
        stiffness_assumed=jnp.broadcast_to(jnp.asarray(k_assumed, jnp.float64), initial_l0.shape),
        velocity_limit=jnp.full(initial_l0.shape, float(settings.actuator.velocity_limit)),
    )


def _at(trajectory, t):
    return trajectory.position(np.array([t]))[0]
