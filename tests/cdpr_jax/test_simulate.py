"""The two-loop controller on a trajectory: events, substeps, convergence, bad settings."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cdpr_jax as cj
from tests.helpers import ROBOTS, solve

ROBOT = cj.load_robot(ROBOTS / "cogiro_paper.yaml")
CIRCLE = cj.Circle(centre=(0.0, 0.0, 2.0), radius=1.0, period=10.0, time_law="quintic")
# a bias of up to +-2 mm per cable (five times the cables' elongation): the loop pays some
# cables out and reels others in, so some cables go slack within the first tenths of a second
SLACKEN = cj.MeasurementErrorModel(
    distribution="uniform", low=-2.0, high=2.0, unit="mm", mode="bias"
)


@pytest.fixture(scope="module")
def slack_run():
    settings = cj.ControllerSettings.build(duration=0.3)
    return cj.simulate(ROBOT, CIRCLE, settings, error_model=SLACKEN), settings


def test_events_are_located_to_1e9_s(slack_run):
    res, settings = slack_run
    assert len(res.events) > 0, "the constructed case must change cable configuration"
    outs = res.outputs
    for _, ev in res.events.head(3).iterrows():
        l, c = int(ev["step"]), int(ev["cable"]) - 1
        # replay the period independently: closed-form l0(t) and the damped FK solver
        s0 = outs.start
        real0 = outs.l0_start[l]
        v0, order = s0.velocity[l], outs.order[l]
        u = np.full(8, settings.actuator.time_constant)

        def g(s, l=l, c=c, real0=real0, v0=v0, order=order):
            l0 = real0 + order * s + (v0 - order) * u * (1 - np.exp(-s / u))
            pose = cj.make_pose(s0.position[l], s0.rotation[l])
            eq = solve(ROBOT, l0, pose)
            assert bool(eq.converged)
            return float(eq.lengths[c] - l0[c])

        a, b = 0.0, settings.timing.dt2
        ga = g(a)
        for _ in range(45):  # bisection to ~3e-17 s
            mid = 0.5 * (a + b)
            gm = g(mid)
            if np.sign(gm) == np.sign(ga):
                a, ga = mid, gm
            else:
                b = mid
        t_true = l * settings.timing.dt2 + 0.5 * (a + b)
        assert abs(ev["time_s"] - t_true) < 1e-9, (ev, t_true)


def test_slack_metrics_are_consistent(slack_run):
    res, settings = slack_run
    ts = res.timeseries
    assert res.metrics["configuration_changes"] == len(res.events)
    for c in range(8):
        frac = res.metrics["slack_fraction"][c]
        steps_slack = (~ts[f"taut_{c + 1}"]).mean()
        assert abs(frac - steps_slack) <= 2 * settings.timing.dt2 / settings.timing.duration * (
            1 + res.metrics["configuration_changes_per_cable"][c]
        )
    assert (ts.filter(like="tension_").filter(regex="^tension").to_numpy() >= 0).all()
    assert res.metrics["not_converged_steps"] == 0
    assert ts["residual_N"].max() < 1e-9


def test_max_tension_is_the_largest_of_the_timeseries(slack_run):
    res, _ = slack_run
    ts = res.timeseries
    peaks = [ts[f"tension_{c + 1}_N"].max() for c in range(8)]
    np.testing.assert_array_equal(res.metrics["max_tension_per_cable_N"], peaks)
    assert res.metrics["max_tension_N"] == max(peaks)


@pytest.mark.heavy
def test_substeps_do_not_change_results_without_events():
    base = cj.ControllerSettings.build(duration=0.05, locate_events=False)
    sub = cj.ControllerSettings.build(duration=0.05, locate_events=False, substeps=3)
    a = cj.simulate(ROBOT, CIRCLE, base).timeseries
    b = cj.simulate(ROBOT, CIRCLE, sub).timeseries
    np.testing.assert_allclose(a[["x_m", "y_m", "z_m"]], b[["x_m", "y_m", "z_m"]], atol=1e-12)
    np.testing.assert_allclose(a.filter(regex="^tension"), b.filter(regex="^tension"), atol=1e-11)


@pytest.mark.slow
def test_tracking_error_converges_with_the_control_periods():
    """No uncertainty: the positioning error falls as dt1 and dt2 shrink (slope of log error
    against log dt1 is at least 1: the sample-and-hold of the commands is first order)."""
    line = cj.Line(start=(0.0, 0.0, 2.0), end=(0.2, 0.1, 2.1), duration=0.4, time_law="quintic")
    errs, dts = [], [0.02, 0.01, 0.005]
    for dt1 in dts:
        s = cj.ControllerSettings.build(
            dt1=dt1,
            dt2=dt1 / 5,
            duration=0.4,
            law="model_inversion",
            measure_every="inner",
            locate_events=False,
        )
        errs.append(cj.simulate(ROBOT, line, s).metrics["max_position_error_m"])
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert slope > 0.9, (errs, slope)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"dt1": 0.005, "dt2": 0.002}, "dt1: must be a multiple of dt2"),
        ({"dt2": -0.001}, "dt2"),
        ({"time_constant": 0.0}, "time_constant"),
        ({"law": "pid"}, "law"),
        ({"duration": 0.0123}, "duration"),
        ({"look_ahead": 0}, "look_ahead"),
        ({"tau_min": 2.0, "tau_max": 1.0}, "tau_min"),
        ({"newton_iterations": 0}, "newton_iterations"),
        ({"newton_extra_iterations": -1}, "newton_extra_iterations"),
    ],
)
def test_bad_settings_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        cj.ControllerSettings.build(**kwargs)


def test_trajectory_outside_workspace_is_refused():
    far = cj.Line(start=(0.0, 0.0, 2.0), end=(30.0, 0.0, 2.0), duration=0.05)
    with pytest.raises(cj.WorkspaceError, match="outside the static workspace"):
        cj.command_schedule(ROBOT, far, cj.ControllerSettings.build(duration=0.05))


def test_bad_stiffness_is_refused():
    with pytest.raises(ValueError, match="stiffness"):
        cj.simulate(
            ROBOT, CIRCLE, cj.ControllerSettings.build(duration=0.05), stiffness=-np.ones(8)
        )


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"stiffness": np.full(8, np.nan)}, "stiffness"),
        ({"stiffness": 1000.0}, "stiffness"),
        ({"stiffness": np.full(8, np.inf)}, "stiffness"),
        ({"stiffness_assumed": np.full(8, np.nan)}, "stiffness_assumed"),
        ({"stiffness_assumed": np.full(8, -1000.0)}, "stiffness_assumed"),
        ({"stiffness_assumed": 0.0}, "stiffness_assumed"),
        ({"stiffness_assumed": np.ones(3)}, "stiffness_assumed"),
        ({"stiffness_assumed": "soft"}, "stiffness_assumed"),
    ],
)
def test_bad_stiffness_arguments_are_refused_before_any_work(monkeypatch, kwargs, name):
    """Every stiffness argument must be finite positive N/m per cable (stiffness_assumed may
    be one value for every cable): ValueError naming it, before the schedule is computed."""
    from cdpr_jax.control import schedule

    def no_work(*args, **kw):
        raise AssertionError("the schedule was computed")

    monkeypatch.setattr(schedule, "tensions_along", no_work)
    settings = cj.ControllerSettings.build(duration=0.05)
    with pytest.raises(ValueError, match=rf"^{name}: need 8 finite positive values"):
        cj.simulate(ROBOT, CIRCLE, settings, **kwargs)
    if name == "stiffness_assumed":
        with pytest.raises(ValueError, match=rf"^{name}: need 8 finite positive values"):
            cj.command_schedule(ROBOT, CIRCLE, settings, kwargs[name])


def test_measurement_keys_reproducible(slack_run):
    res, settings = slack_run
    again = cj.simulate(ROBOT, CIRCLE, settings, error_model=SLACKEN, key=jax.random.key(0))
    np.testing.assert_array_equal(res.timeseries.to_numpy(float), again.timeseries.to_numpy(float))


@pytest.mark.parametrize("angle", [1e-9, 1e-4, 0.3, 1.5, 2.5, 3.1])
def test_orientation_error_is_the_rotation_angle(angle):
    # the metric's angle of rd^T r, from elementwise products only, against the angle of a
    # constructed relative rotation (any axis, any reference orientation)
    from cdpr_jax.engine.step import _angle_between

    rng = np.random.default_rng(3)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    rd = np.asarray(cj.rotation_from_vector(rng.normal(size=3)))
    r = rd @ np.asarray(cj.rotation_from_vector(angle * axis))
    got = float(_angle_between(rd, r))
    # the sine branch (small angles) is exact to round-off relative to the angle; the cosine
    # branch (large angles) to about 1e-15 / sin(angle) rad absolute
    assert got == pytest.approx(angle, rel=1e-9, abs=1e-13)


def test_extra_newton_iterations_go_only_to_the_samples_that_missed():
    """A batch where one sample starts at its equilibrium's neighbourhood and one far from it:
    with 1 Newton iteration and up to 3 extra, both end within the tolerance; the near sample's
    result is bit-identical alone and in the batch (the extra iterations ran for the far one
    only), and the far sample's equals that of 1 + j plain iterations for some j <= 3."""
    from cdpr_jax.engine.step import _accepted, _more_iterations, _newton_fixed
    from cdpr_jax.physics.kinematics import Pose
    from cdpr_jax.physics.newton_rows import newton_rows

    settings = cj.ControllerSettings.build(newton_iterations=1, newton_extra_iterations=3)
    start = cj.make_pose([0.0, 0.0, 2.0])
    l0 = cj.inverse_kinematics(ROBOT, start) - 0.4e-3
    k = ROBOT.stiffness
    eq = cj.solve_equilibrium(ROBOT, l0, start)
    near = cj.make_pose(np.asarray(eq.position) + 1e-7, eq.rotation)
    far = cj.make_pose(np.asarray(eq.position) + np.array([2e-4, -1e-4, 3e-4]), eq.rotation)
    assert not bool(_newton_fixed(ROBOT, l0, k, far, 1, settings.solver.newton_tol).converged)

    @jax.jit
    def solve_batch(a, b, p):  # the fixed iteration, then the extra ones (before any rescue)
        tol = settings.solver.newton_tol
        fixed = newton_rows(ROBOT, a, b, p, 1, tol)
        accepted = _accepted(fixed, settings.solver.branch_radius)
        return _more_iterations(ROBOT, a, b, fixed, accepted, p, settings)[0]

    def batch(*poses):
        p = Pose(jnp.stack([q.position for q in poses]), jnp.stack([q.rotation for q in poses]))
        n = len(poses)
        return solve_batch(jnp.tile(l0, (n, 1)), jnp.tile(k, (n, 1)), p)

    pose2, _, rnorm2, conv2, _, _ = batch(near, far)
    pose1, _, rnorm1, conv1, _, _ = batch(near)
    assert bool(conv2.all()) and bool(conv1.all())
    assert float(rnorm2.max()) <= settings.solver.newton_tol
    np.testing.assert_array_equal(pose2.position[0], pose1.position[0])
    np.testing.assert_array_equal(pose2.rotation[0], pose1.rotation[0])
    assert float(rnorm2[0]) == float(rnorm1[0])
    one = Pose(far.position[None], far.rotation[None])
    ends = jax.jit(
        lambda p: [
            newton_rows(ROBOT, l0[None], k[None], p, n, settings.solver.newton_tol).pose
            for n in (2, 3, 4)
        ]
    )(one)
    gaps = [float(np.max(np.abs(e.position[0] - pose2.position[1]))) for e in ends]
    assert min(gaps) <= 1e-15, gaps
    np.testing.assert_allclose(pose2.position[1], eq.position, atol=1e-11)


@pytest.mark.heavy
def test_velocity_limit_of_the_schedule_bounds_the_orders():
    """The actuators' velocity limit is an array of the command schedule (traceable, so
    tunable): a schedule with a limit gives orders within it, attained, where the same
    settings without one order faster."""
    line = cj.Line(start=(0.0, 0.0, 2.0), end=(0.05, 0.02, 2.01), duration=0.2, time_law="constant")
    settings = cj.ControllerSettings.build(
        duration=0.02, law="velocity", measure_every="inner", locate_events=False
    )
    base = cj.command_schedule(ROBOT, line, settings)
    limited = base._replace(velocity_limit=jnp.full(8, 0.05))
    runs = {
        name: cj.simulate(ROBOT, line, settings, gains=(100.0, 2.0), schedule=s)
        for name, s in (("free", base), ("limited", limited))
    }
    free = np.abs(np.asarray(runs["free"].outputs.order))
    lim = np.abs(np.asarray(runs["limited"].outputs.order))
    assert free.max() > 0.06
    assert lim.max() <= 0.05 and lim.max() == pytest.approx(0.05, rel=1e-12)
