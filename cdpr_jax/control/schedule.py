"""The high-level loop, computed once per trajectory: it does not depend on the sample.

At every k dt1 the high level takes the desired pose at (k + look_ahead) dt1, the exact
minimum-norm tensions there (with tau_min <= tau <= tau_max) and sends the rest-length
command l0c_k = rho(Xd) - tau / K_assumed. The schedule also holds, at every inner instant
l dt2, the desired pose and the optimal tensions there: the references of the error metrics.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cdpr_jax.physics.kinematics import Pose
from cdpr_jax.physics.robot import Robot
from cdpr_jax.physics.tension import optimal_tensions, rest_length_command

__all__ = ["ControllerSettings", "CommandSchedule", "command_schedule", "WorkspaceError"]

LAWS = ("proportional", "velocity", "model_inversion")


class WorkspaceError(ValueError):
    """The trajectory leaves the static workspace (no admissible tensions at some pose)."""


@dataclasses.dataclass(frozen=True)
class ControllerSettings:
    """Static settings of the two-loop controller and of the simulation (SI units).

    Attributes:
        dt1: s, high-level period. dt2: s, inner period; dt1 must be a multiple of dt2.
        duration: s, simulated time (a multiple of dt1).
        look_ahead: the high level aims at the desired pose of (k + look_ahead) dt1.
        law: inner velocity law: "proportional" (Kp (l0c - l0m), the paper's example),
            "velocity" (Vc + kp (Vc - Vm), section 5) or "model_inversion" (the order that
            brings l0 to l0c at the target time by the actuator model).
        measure_every: "outer" (l0m measured at k dt1 and held, as in the paper's example) or
            "inner" (measured at every l dt2).
        target: time horizon of the "velocity" and "model_inversion" laws: "target_time"
            ((k + look_ahead) dt1) or "next_command" ((k + 1) dt1).
        time_constant: s, actuator time constant U (scalar: every cable).
        velocity_limit: m/s, bound on |order| (inf: none).
        tau_min, tau_max: N, bounds of the tension distribution.
        substeps: FK solves per inner period (>= 1); the intermediate solves detect and locate
            configuration changes inside the period (states are reported at period ends).
        newton_iterations: Newton iterations every FK solve gets from the warm start (1: the
            secant predictor starts within O(dt2^2) of the equilibrium and one iteration meets
            `newton_tol`; measured on the paper's case 2, 256 samples x 10 s, no solve needed
            more, and the run metrics moved by at most 1e-13 m, 1e-13 rad and 1e-10 N against
            2 iterations).
        newton_extra_iterations: further Newton iterations, one at a time, for the samples
            whose first ones were not accepted (>= 0; gathered in small groups, so that a
            sample's result does not depend on the others and the work follows their number):
            safeguarded by a trust region and energy backtracking (the plain iteration where
            the full step is good). Samples that still miss go to the rescue (the damped
            solver from the previous pose; after a jump, the continuation of `jump_pieces`).
            Measured on the case-2 reading (cm, fresh, encoder), 1024 samples x 0.5 s: 3, 6
            and 10 leave 837, 147 and 0 sample-periods to the rescue. The event search
            (`locate_events`) runs newton_iterations + newton_extra_iterations plain
            iterations per FK solve.
        newton_tol: N, residual tolerance of the FK.
        branch_radius: m, the farthest the platform may move in one FK solve (one inner
            period or substep) and still count as the same kinematic branch. An
            equilibrium found farther away is another branch (the quasi-static model cannot
            say how the platform would get there): the sample is then lost (NaN pose,
            `not_converged`, `lost_steps`), never continued on a silently different branch.
        jump_pieces: pieces of the continuation in the rest lengths that follows a jump of the
            real rest lengths (a fresh measurement error at the encoder) when the fast path
            (the tangent predictor and Newton iterations) does not reach an equilibrium within
            `branch_radius`: the rest lengths move from before to after the jump in this many
            equal pieces, each solved by the damped FK from the piece before (>= 1).
        locate_events: locate every cable-configuration change in time by a safeguarded
            secant on the event function (True), or by linear interpolation of it between
            the FK solves (False: cheaper, first order in dt2).
    """

    dt1: float = 0.005
    dt2: float = 0.001
    duration: float = 10.0
    look_ahead: int = 2
    law: str = "proportional"
    measure_every: str = "outer"
    target: str = "target_time"
    time_constant: float = 0.1
    velocity_limit: float = math.inf
    tau_min: float = 0.0
    tau_max: float = math.inf
    substeps: int = 1
    newton_iterations: int = 1
    newton_extra_iterations: int = 10
    newton_tol: float = 1e-9
    locate_events: bool = True
    branch_radius: float = 0.05
    jump_pieces: int = 4

    def __post_init__(self) -> None:
        for name in (
            "dt1",
            "dt2",
            "duration",
            "time_constant",
            "velocity_limit",
            "newton_tol",
            "branch_radius",
        ):
            v = float(getattr(self, name))
            if not v > 0 or math.isnan(v):
                raise ValueError(f"{name}: must be positive, got {v}")
        ratio = self.dt1 / self.dt2
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ValueError(f"dt1: must be a multiple of dt2, got dt1={self.dt1}, dt2={self.dt2}")
        n1 = self.duration / self.dt1
        if abs(n1 - round(n1)) > 1e-9 * max(n1, 1) or round(n1) < 1:
            raise ValueError(f"duration: must be a multiple of dt1, got {self.duration}")
        if self.law not in LAWS:
            raise ValueError(f"law: unknown inner law {self.law!r}; choose one of {LAWS}")
        if self.measure_every not in ("outer", "inner"):
            raise ValueError(f"measure_every: 'outer' or 'inner', got {self.measure_every!r}")
        if self.target not in ("target_time", "next_command"):
            raise ValueError(f"target: 'target_time' or 'next_command', got {self.target!r}")
        if int(self.look_ahead) < 1:
            raise ValueError(f"look_ahead: must be >= 1 high-level period, got {self.look_ahead}")
        if int(self.substeps) < 1 or int(self.newton_iterations) < 1:
            raise ValueError("substeps and newton_iterations: must be >= 1")
        if int(self.jump_pieces) < 1:
            raise ValueError(f"jump_pieces: must be >= 1, got {self.jump_pieces}")
        if int(self.newton_extra_iterations) < 0:
            raise ValueError(
                f"newton_extra_iterations: must be >= 0, got {self.newton_extra_iterations}"
            )
        if not (0 <= self.tau_min < self.tau_max):
            raise ValueError(
                f"tau_min/tau_max: need 0 <= tau_min < tau_max, got {self.tau_min}, {self.tau_max}"
            )

    @property
    def ratio(self) -> int:
        """Inner periods per high-level period."""
        return int(round(self.dt1 / self.dt2))

    @property
    def n_outer(self) -> int:
        return int(round(self.duration / self.dt1))

    @property
    def n_inner(self) -> int:
        return self.n_outer * self.ratio


class CommandSchedule(NamedTuple):
    """Sample-independent arrays of one trajectory (SI units).

    l0c (K, m) m: command of high-level period k. target_time (K,) s: pose time it aims at.
    desired_position (L+1, 3) m, desired_rotation (L+1, 3, 3): desired pose at l dt2.
    optimal_tension (L+1, m) N: optimal tensions at the desired pose at l dt2.
    initial_l0 (m,) m: rest lengths at t = 0 (the robot at rest in its optimal tensions).
    stiffness_assumed (m,) N/m: the stiffness the high level assumes in its commands.
    velocity_limit (m,) m/s: the bound on |order| of each actuator (inf: none), from
    `ControllerSettings.velocity_limit`; an array here, so that it may be traced (tuned).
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


def _tensions(robot, positions, rotations, tau_min, tau_max):
    # one compiled program per robot size and waypoint count, reused across studies
    return _tensions_jit(
        robot,
        jnp.asarray(positions),
        jnp.asarray(rotations),
        jnp.asarray(float(tau_min)),
        jnp.asarray(float(tau_max)),
    )


def command_schedule(
    robot: Robot, trajectory, settings: ControllerSettings, stiffness_assumed=None
) -> CommandSchedule:
    """Compute the high-level commands and the references of one trajectory.

    Raises WorkspaceError when the tensions are infeasible at a pose of the trajectory.
    """
    k_assumed = robot.stiffness if stiffness_assumed is None else jnp.asarray(stiffness_assumed)
    n_outer, n_inner = settings.n_outer, settings.n_inner
    t_inner = np.arange(n_inner + 1) * settings.dt2
    t_target = (np.arange(n_outer) + settings.look_ahead) * settings.dt1
    pos_i, rot_i = trajectory.position(t_inner), trajectory.rotation(t_inner)
    pos_t, rot_t = trajectory.position(t_target), trajectory.rotation(t_target)
    sol_i = _tensions(robot, pos_i, rot_i, settings.tau_min, settings.tau_max)
    sol_t = _tensions(robot, pos_t, rot_t, settings.tau_min, settings.tau_max)
    for sol, times in ((sol_i, t_inner), (sol_t, t_target)):
        bad = ~np.asarray(sol.feasible)
        if bad.any():
            i = int(np.argmax(bad))
            where = np.round(_at(trajectory, times[i]), 6).tolist()
            raise WorkspaceError(
                f"trajectory: no admissible tensions in [{settings.tau_min}, {settings.tau_max}]"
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
        optimal_tension=sol_i.tensions,
        initial_l0=initial_l0,
        stiffness_assumed=jnp.broadcast_to(jnp.asarray(k_assumed, jnp.float64), initial_l0.shape),
        velocity_limit=jnp.full(initial_l0.shape, float(settings.velocity_limit)),
    )


def _at(trajectory, t):
    return trajectory.position(np.array([t]))[0]
