"""Initial-pose error: the platform starts off the trajectory's first pose."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cdpr_jax as cj
from cdpr_jax.engine.simulate import sample_params
from cdpr_jax.engine.step import init_state
from tests.cdpr_jax.test_montecarlo import CIRCLE, ROBOT

SETTINGS = cj.ControllerSettings.build(duration=0.6, locate_events=False)
POSE_ERROR = cj.InitialPoseErrorModel("uniform", position=0.01, orientation=0.005)
STUDY = cj.Study(ROBOT, CIRCLE, SETTINGS, initial_pose_error=POSE_ERROR)


def test_model_validation_names_the_field():
    with pytest.raises(ValueError, match="distribution"):
        cj.InitialPoseErrorModel("cauchy")
    with pytest.raises(ValueError, match="position: must be >= 0"):
        cj.InitialPoseErrorModel("normal", position=-1.0)
    with pytest.raises(ValueError, match="orientation: must be finite"):
        cj.InitialPoseErrorModel("normal", orientation=float("nan"))
    assert not cj.InitialPoseErrorModel("uniform").active


def test_offsets_follow_the_model():
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(4000))
    x = np.asarray(jax.vmap(lambda k: cj.initial_pose_offset(POSE_ERROR, k))(keys))
    assert np.all(np.abs(x[:, :3]) <= 0.01) and np.all(np.abs(x[:, 3:]) <= 0.005)
    # uniform on [-a, a]: standard deviation a / sqrt(3), to 5 % with 4000 draws
    np.testing.assert_allclose(x.std(axis=0), np.repeat([0.01, 0.005], 3) / np.sqrt(3), rtol=0.05)
    normal = cj.InitialPoseErrorModel("normal", position=0.002)
    y = np.asarray(jax.vmap(lambda k: cj.initial_pose_offset(normal, k))(keys))
    np.testing.assert_allclose(y[:, :3].std(axis=0), 0.002, rtol=0.05)
    assert np.all(y[:, 3:] == 0.0)
    none = jax.vmap(lambda k: cj.initial_pose_offset(cj.InitialPoseErrorModel(), k))(keys)
    assert not np.any(np.asarray(none))


def test_start_is_the_equilibrium_at_the_offset_pose():
    """With the real stiffness equal to the assumed one, the rest lengths commanded for the
    offset pose hold the platform exactly there, in the optimal tensions of that pose."""
    schedule = cj.command_schedule(ROBOT, CIRCLE, SETTINGS)
    offset = jnp.asarray([0.008, -0.005, 0.003, 0.004, -0.002, 0.001])
    params = sample_params(ROBOT, SETTINGS, initial_offset=offset)
    state, admissible = init_state(
        ROBOT, schedule, params, cj.MeasurementErrorModel(), SETTINGS, perturbed=True
    )
    assert bool(admissible)
    p0 = schedule.desired_position[0]
    r0 = schedule.desired_rotation[0]
    np.testing.assert_allclose(state.position, p0 + offset[:3], atol=1e-9)
    np.testing.assert_allclose(state.rotation, cj.rotation_from_vector(offset[3:]) @ r0, atol=1e-9)
    pose = cj.make_pose(state.position, state.rotation)
    assert float(jnp.linalg.norm(cj.residual(ROBOT, state.l0, ROBOT.stiffness, pose))) < 1e-9
    tau = cj.optimal_tensions(ROBOT, pose).tensions
    terms = cj.static_terms(ROBOT, state.l0, ROBOT.stiffness, pose)
    np.testing.assert_allclose(terms.tensions, tau, atol=1e-7)


@pytest.mark.heavy
def test_engine_equals_simulate_and_the_error_decays():
    res = cj.run_montecarlo(STUDY, 6, jax.random.key(5), chunk_steps=100, progress=False)
    i = 4
    key = jax.random.fold_in(jax.random.key(5), i)
    offset = cj.initial_pose_offset(POSE_ERROR, jax.random.fold_in(key, 2))
    one = cj.simulate(ROBOT, CIRCLE, SETTINGS, initial_offset=offset)
    np.testing.assert_allclose(
        res.per_sample["max_position_error_m"][i], one.metrics["max_position_error_m"], rtol=1e-12
    )
    err = one.timeseries["position_error_m"].to_numpy()
    # the platform starts |dp| away (up to the first period's motion) and the stable loop
    # brings it back: the largest error of each 0.1 s window falls (the rest-length errors
    # ring with the loop's 0.2 s period, Kp = 100 1/s on U = 0.1 s, and decay), down to a
    # fifth of the start after 0.5 s (the nominal tracking error here is 2e-4 m)
    assert err[0] == pytest.approx(float(jnp.linalg.norm(offset[:3])), rel=0.05)
    window = err.reshape(-1, 100).max(axis=1)
    assert np.all(np.diff(window) < 0) and window[-1] < 0.2 * err[0]
    # every sample starts off the trajectory, by at most the box's half-diagonal
    top = res.per_sample["max_position_error_m"].to_numpy()
    assert np.all(top > 1e-3) and np.all(top < 0.01 * np.sqrt(3) * 1.05)


def test_start_outside_the_workspace_is_refused():
    far = cj.Study(
        ROBOT, CIRCLE, SETTINGS, initial_pose_error=cj.InitialPoseErrorModel("uniform", 50.0)
    )
    with pytest.raises(cj.WorkspaceError, match="initial_pose_error: .* samples start outside"):
        cj.run_montecarlo(far, 4, jax.random.key(0), progress=False)
    with pytest.raises(cj.WorkspaceError, match="initial_offset"):
        cj.simulate(ROBOT, CIRCLE, SETTINGS, initial_offset=[50.0, 0, 0, 0, 0, 0])


@pytest.mark.heavy
def test_batched_start_equals_the_damped_fk():
    """init_batch (plain Newton from the start pose where it converges to a stable equilibrium
    nearby, the damped FK elsewhere) gives init_state's start states: a +-5 % stiffness spread,
    start offsets (none for two samples), and one sample whose every other cable is 20 times
    softer than assumed (a cable goes slack on the way: the plain iterations miss and the
    sample takes the damped FK)."""
    from cdpr_jax.engine.step import INIT_NEWTON, _start_conditions, init_batch
    from cdpr_jax.physics.newton_rows import newton_rows

    schedule = cj.command_schedule(ROBOT, CIRCLE, SETTINGS)
    rng = np.random.default_rng(4)
    n = 6
    k = np.asarray(ROBOT.stiffness) * (1 + rng.uniform(-0.05, 0.05, (n, 8)))
    k[3] = np.asarray(ROBOT.stiffness) * np.array([1.0, 0.05] * 4)
    offsets = np.concatenate([rng.uniform(-0.01, 0.01, (n, 3)), np.zeros((n, 3))], axis=1)
    offsets[[0, 3]] = 0.0
    each = [sample_params(ROBOT, SETTINGS, k[s], initial_offset=offsets[s]) for s in range(n)]
    params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *each)
    model = cj.MeasurementErrorModel()
    ref, ok_ref = jax.vmap(lambda p: init_state(ROBOT, schedule, p, model, SETTINGS, True))(params)
    got, ok = jax.jit(lambda p: init_batch(ROBOT, schedule, p, model, SETTINGS, True))(params)
    np.testing.assert_array_equal(ok, ok_ref)
    np.testing.assert_allclose(got.position, ref.position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.rotation, ref.rotation, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.lengths, ref.lengths, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got.taut, ref.taut)
    for name in ("l0", "velocity", "l0m_held", "increment", "error"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
    for s in range(n):
        pose = cj.make_pose(got.position[s], got.rotation[s])
        assert float(jnp.linalg.norm(cj.residual(ROBOT, got.l0[s], k[s], pose))) < 1e-8
    # the soft sample is one the plain iterations do not solve (the fallback ran)
    pose0, _, _, l0_real, _ = jax.vmap(
        lambda p: _start_conditions(ROBOT, schedule, p, model, SETTINGS, True)
    )(params)
    conv = newton_rows(
        ROBOT, l0_real, jnp.asarray(k), pose0, INIT_NEWTON, SETTINGS.solver.newton_tol
    )[3]
    assert not bool(conv[3]) and bool(np.delete(np.asarray(conv), 3).all())
