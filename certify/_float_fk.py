"""A small float64 forward-kinematics engine (NumPy only) that builds the records of the
certify tests and benchmarks, independently of the JAX simulator and of the verification
code.

The pose is (p, R) with rotation-vector updates R <- exp([dtheta]x) R, tensions
tau_i = K_i (rho_i - l0_i) for the cables of a given taut set, and Newton's method with a
central finite-difference Jacobian (`solve_fk`). Over a period the rest lengths follow the
record's actuator model (`StepRecord.l0_at`) and each configuration change is located by
bisection on the sign of the event function rho_i - l0_i (`simulate_period`); a jump of the
rest lengths is followed by continuation along their straight path (`continue_in_l0`).
`cogiro_record` and `cogiro_jump_record` build paper-like CoGiRo records.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._record import Flag, StepRecord

#: CoGiRo exit points A_i (world, m) and platform points b_i (platform frame, m),
#: from the published CoGiRo geometry (CASPR, November 2015; see configs/robots/cogiro.yaml).
COGIRO_A = np.array(
    [
        [-7.1775, -5.4361, 5.3911],
        [-7.4594, -5.1504, 5.3999],
        [-7.3911, 5.1940, 5.3976],
        [-7.1026, 5.4753, 5.4094],
        [7.2398, 5.3759, 5.4093],
        [7.5208, 5.0851, 5.4200],
        [7.4461, -5.2539, 5.3874],
        [7.1608, -5.5342, 5.3973],
    ]
)
COGIRO_B = np.array(
    [
        [0.5032, -0.4928, 0.0],
        [-0.5097, 0.3508, 0.9976],
        [-0.5032, -0.2700, 0.0],
        [0.4960, 0.3561, 0.9996],
        [-0.5032, 0.4928, 0.0],
        [0.4998, -0.3404, 0.9991],
        [0.5021, 0.2750, -0.0007],
        [-0.5045, -0.3463, 0.9976],
    ]
)
#: The paper's case-2 real stiffness (N/m).
PAPER_CASE2_STIFFNESS = np.array([1050.0, 900.0, 950.0, 1020.0, 1010.0, 1000.0, 1040.0, 980.0])


@dataclasses.dataclass(frozen=True)
class Robot:
    """Geometry (m), stiffness (m,) N/m, mass kg, gravity m/s^2, centre of mass (3,) m."""

    exit_points: np.ndarray
    platform_points: np.ndarray
    stiffness: np.ndarray
    mass: float
    gravity: float = 9.81
    centre_of_mass: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))


def cogiro_paper_robot(stiffness: np.ndarray | None = None) -> Robot:
    """The paper's CoGiRo variant: weight 1 N, K = 1000 N/m unless given, c at the origin."""
    k = np.full(8, 1000.0) if stiffness is None else np.asarray(stiffness, dtype=float)
    return Robot(COGIRO_A.copy(), COGIRO_B.copy(), k, 1.0 / 9.81)


def rotvec_matrix(theta: np.ndarray) -> np.ndarray:
    """exp([theta]x) (3, 3) by Rodrigues' formula (series near 0)."""
    t = float(np.linalg.norm(theta))
    k = np.array([[0, -theta[2], theta[1]], [theta[2], 0, -theta[0]], [-theta[1], theta[0], 0]])
    if t < 1e-6:
        a, b = 1 - t * t / 6, 0.5 - t * t / 24
    else:
        a, b = np.sin(t) / t, (1 - np.cos(t)) / (t * t)
    return np.eye(3) + a * k + b * (k @ k)


def cable_lengths(robot: Robot, p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """|A_i - B_i| (m,) m at pose (p, R)."""
    return np.linalg.norm(robot.exit_points - p - robot.platform_points @ r.T, axis=1)


def wrench_matrix(robot: Robot, p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """W (6, m): column i = (u_i, (R b_i) x u_i), u_i the unit vector from B_i to A_i."""
    rb = robot.platform_points @ r.T
    d = robot.exit_points - p - rb
    u = d / np.linalg.norm(d, axis=1)[:, None]
    return np.vstack([u.T, np.cross(rb, u).T])


def gravity_wrench(robot: Robot, r: np.ndarray) -> np.ndarray:
    w = np.array([0.0, 0.0, -robot.mass * robot.gravity])
    return np.concatenate([w, np.cross(r @ robot.centre_of_mass, w)])


def min_norm_tensions(robot: Robot, p: np.ndarray, r: np.ndarray, fixed: dict | None = None):
    """Minimum-norm tensions (m,) N with W tau = -w, some cables' tensions fixed (dict i->N)."""
    w_mat = wrench_matrix(robot, p, r)
    rhs = -gravity_wrench(robot, r)
    tau = np.zeros(robot.exit_points.shape[0])
    free = np.ones(tau.shape[0], dtype=bool)
    for i, v in (fixed or {}).items():
        tau[i] = v
        free[i] = False
        rhs = rhs - w_mat[:, i] * v
    tau[free] = np.linalg.pinv(w_mat[:, free]) @ rhs
    return tau


def residual(robot: Robot, l0, taut, p, r) -> np.ndarray:
    """Equilibrium wrench (6,) N, N m for the taut set (bool (m,))."""
    rho = cable_lengths(robot, p, r)
    tau = np.where(taut, robot.stiffness * (rho - l0), 0.0)
    return wrench_matrix(robot, p, r) @ tau + gravity_wrench(robot, r)


def solve_fk(robot: Robot, l0, taut, p0, r0, tol: float = 1e-14, max_iter: int = 50):
    """Float Newton (finite-difference Jacobian) for the pose (p (3,), R (3, 3))."""
    p, r = np.array(p0, dtype=float), np.array(r0, dtype=float)
    taut = np.asarray(taut, dtype=bool)
    for _ in range(max_iter):
        f = residual(robot, l0, taut, p, r)
        jac = np.empty((6, 6))
        for k in range(6):
            h = 1e-7
            dp, dth = np.zeros(3), np.zeros(3)
            (dp if k < 3 else dth)[k % 3] = h
            fp = residual(robot, l0, taut, p + dp, rotvec_matrix(dth) @ r)
            fm = residual(robot, l0, taut, p - dp, rotvec_matrix(-dth) @ r)
            jac[:, k] = (fp - fm) / (2 * h)
        step = np.linalg.solve(jac, -f)
        p = p + step[:3]
        r = rotvec_matrix(step[3:]) @ r
        if np.max(np.abs(step)) < tol:
            break
    return p, r


def _violation(robot, l0, taut, p, r) -> np.ndarray:
    """Per cable: > 0 where the configuration is violated (taut with negative tension, ...)."""
    gap = cable_lengths(robot, p, r) - l0
    return np.where(taut, -gap, gap)


def simulate_period(robot: Robot, p0, r0, taut0, l0_at, dt: float, n_bisect: int = 60):
    """Follow the equilibrium over [0, dt] with configuration changes found by bisection.

    l0_at(s) -> (m,) rest lengths. Returns (p, R, taut, events) with events a list of
    (cable, s_event float, 'taut->slack' | 'slack->taut').
    """
    p, r, taut, s0 = np.array(p0), np.array(r0), np.array(taut0, dtype=bool), 0.0
    events = []
    for _ in range(robot.exit_points.shape[0] + 1):
        p1, r1 = solve_fk(robot, l0_at(dt), taut, p, r)
        bad = _violation(robot, l0_at(dt), taut, p1, r1) > 0
        if not bad.any():
            return p1, r1, taut, events
        best = None
        for k in np.flatnonzero(bad):
            lo, hi = s0, dt
            pl, rl = p, r
            for _ in range(n_bisect):
                mid = 0.5 * (lo + hi)
                pm, rm = solve_fk(robot, l0_at(mid), taut, pl, rl)
                if _violation(robot, l0_at(mid), taut, pm, rm)[k] > 0:
                    hi = mid
                else:
                    lo, pl, rl = mid, pm, rm
            if best is None or lo < best[1]:
                best = (int(k), lo, pl, rl)
        k, s0, p, r = best
        events.append((k, s0, "taut->slack" if taut[k] else "slack->taut"))
        taut = taut.copy()
        taut[k] = not taut[k]
    raise RuntimeError("too many configuration changes in one period")


def make_record(
    robot: Robot,
    p_start,
    r_start,
    l0_start,
    velocity_start,
    order,
    taut_start=None,
    dt: float = 1e-3,
    time_constant: float = 0.1,
    sample_id: int = 0,
    step_index: int = 0,
) -> tuple[StepRecord, list]:
    """A StepRecord whose end pose is this engine's float result; also returns its events."""
    m = robot.exit_points.shape[0]
    taut0 = np.ones(m, dtype=bool) if taut_start is None else np.asarray(taut_start, bool)
    base = dict(
        sample_id=sample_id,
        step_index=step_index,
        t0=step_index * dt,
        dt=dt,
        exit_points=robot.exit_points,
        platform_points=robot.platform_points,
        mass=robot.mass,
        centre_of_mass=robot.centre_of_mass,
        gravity=robot.gravity,
        stiffness=robot.stiffness,
        position_start=p_start,
        rotation_start=r_start,
        taut_start=taut0,
        l0_start=l0_start,
        velocity_start=velocity_start,
        order=order,
        time_constant=np.full(m, time_constant),
        position_end=p_start,
        rotation_end=r_start,
        taut_end=taut0,
    )
    draft = StepRecord(**base)
    p1, r1, taut1, events = simulate_period(robot, p_start, r_start, taut0, draft.l0_at, dt)
    base.update(position_end=p1, rotation_end=r1, taut_end=taut1)
    base["flags"] = int(Flag.CC_CHANGE) if events else 0
    return StepRecord(**base), events


def _random_start(rng: np.random.Generator, stiffness):
    """The paper's robot (`stiffness` N/m) and a random pose near (0, 0, 2) (up to 5 cm and
    0.01 rad per axis off), with the cable lengths there: (robot, p, R, rho)."""
    robot = cogiro_paper_robot(stiffness)
    p = np.array([0.0, 0.0, 2.0]) + rng.uniform(-0.05, 0.05, 3)
    r = rotvec_matrix(rng.uniform(-0.01, 0.01, 3))
    return robot, p, r, cable_lengths(robot, p, r)


def cogiro_record(
    rng: np.random.Generator,
    stiffness: np.ndarray | None = PAPER_CASE2_STIFFNESS,
    speed: float = 5e-3,
    slack_cable: int | None = None,
    event: str | None = None,
    step_index: int = 0,
    sample_id: int = 0,
) -> tuple[StepRecord, list]:
    """A paper-like CoGiRo step near (0, 0, 2): random orders of a few mm/s.

    event='taut->slack': cable `slack_cable` starts with a small tension and its rest length
    grows through rho during the period. event='slack->taut': it starts slightly slack and
    its rest length shrinks through |A B|. The start pose is the float equilibrium.
    """
    robot, p, r, rho = _random_start(rng, stiffness)
    m = 8
    taut = np.ones(m, dtype=bool)
    order = rng.uniform(-speed, speed, m)
    v0 = order + rng.uniform(-speed, speed, m) * 0.2
    if event is None:
        tau = min_norm_tensions(robot, p, r)
        l0 = rho - tau / robot.stiffness
    else:
        k = 0 if slack_cable is None else slack_cable
        eps = 1e-3  # N, small tension (or, for slack->taut, the slack gap K * 1e-6 m)
        tau = min_norm_tensions(robot, p, r, fixed={k: eps if event == "taut->slack" else 0.0})
        l0 = rho - tau / robot.stiffness
        if event == "taut->slack":
            order[k], v0[k] = 2e-2, 2e-2  # grows eps / K = 1e-6 m in ~0.05 ms
        else:
            taut[k] = False
            l0[k] = rho[k] + 1e-6
            order[k], v0[k] = -4e-3, -4e-3
    p, r = solve_fk(robot, l0, taut, p, r)
    return make_record(robot, p, r, l0, v0, order, taut, sample_id=sample_id, step_index=step_index)


def continue_in_l0(robot: Robot, p0, r0, taut0, l0_from, l0_to, n_steps: int = 8):
    """The equilibrium reached by continuation along l0(lam) = l0_from + lam (l0_to - l0_from),
    lam in [0, 1], from the equilibrium (p0, R0, taut0) at l0_from (the model's definition of
    the equilibrium after a jump of the rest lengths). Returns (p, R, taut, events) with
    events a list of (cable, lam_event, direction)."""
    l0_from, l0_to = np.asarray(l0_from, float), np.asarray(l0_to, float)
    p, r, taut = np.array(p0, float), np.array(r0, float), np.array(taut0, bool)
    events = []
    h = 1.0 / n_steps
    for k in range(n_steps):

        def l0_at(s, k=k):
            return l0_from + (k * h + s) * (l0_to - l0_from)

        p, r, taut, evs = simulate_period(robot, p, r, taut, l0_at, h)
        events += [(c, k * h + s, d) for c, s, d in evs]
    return p, r, taut, events


def make_jump_record(
    robot: Robot,
    p_before,
    r_before,
    taut_before,
    l0_before,
    l0_start,
    velocity_start,
    order,
    dt: float = 1e-3,
    time_constant: float = 0.1,
    sample_id: int = 0,
    step_index: int = 0,
) -> tuple[StepRecord, list, list]:
    """A StepRecord of a period that starts at a jump of the rest lengths from l0_before to
    l0_start: the start pose is the continuation's equilibrium, the end pose this engine's
    float result. Returns (record, jump events (cable, lam, direction), period events)."""
    p, r, taut, jump_events = continue_in_l0(
        robot, p_before, r_before, taut_before, l0_before, l0_start
    )
    rec, events = make_record(
        robot, p, r, l0_start, velocity_start, order, taut, dt, time_constant, sample_id,
        step_index,
    )  # fmt: skip
    rec = dataclasses.replace(
        rec,
        l0_before=l0_before,
        position_before=p_before,
        rotation_before=r_before,
        taut_before=taut_before,
        flags=rec.flags | (int(Flag.CC_CHANGE) if jump_events else 0),
    )
    return rec, jump_events, events


def cogiro_jump_record(
    rng: np.random.Generator,
    jump: float = 1e-5,
    event: str | None = None,
    cable: int = 0,
    speed: float = 5e-3,
    sample_id: int = 0,
    step_index: int = 0,
) -> tuple[StepRecord, list, list]:
    """A paper-like CoGiRo period that starts at a jump of every real rest length by up to
    `jump` m (uniform, either sign). event='taut->slack': cable `cable` starts with 1 mN of
    tension and its rest length grows by 10 um in the jump (it goes slack on the way);
    'slack->taut': it starts 1 um slack and its rest length shrinks by 2 um; the other
    cables then jump by a tenth of `jump`. (Cable 1 with rng seed 0 or 1 gives consistent
    states: the other cables keep a positive tension.)"""
    robot, p, r, rho = _random_start(rng, PAPER_CASE2_STIFFNESS)
    m = 8
    taut = np.ones(m, dtype=bool)
    fixed = None if event is None else {cable: 1e-3 if event == "taut->slack" else 0.0}
    tau = min_norm_tensions(robot, p, r, fixed=fixed)
    l0 = rho - tau / robot.stiffness
    delta = rng.uniform(-jump, jump, m) * (1.0 if event is None else 0.1)
    if event == "slack->taut":
        taut[cable] = False
        l0[cable] = rho[cable] + 1e-6
        delta[cable] = -2e-6
    elif event == "taut->slack":
        delta[cable] = 1e-5
    p, r = solve_fk(robot, l0, taut, p, r)
    order = rng.uniform(-speed, speed, m)
    v0 = order + rng.uniform(-speed, speed, m) * 0.2
    return make_jump_record(
        robot, p, r, taut, l0, l0 + delta, v0, order, sample_id=sample_id, step_index=step_index
    )
