"""The NumPy baseline of the benchmark computes the same step as the JAX kernel."""

import jax
import jax.numpy as jnp
import numpy as np

import cdpr_jax as cj
from cdpr_jax import bench
from cdpr_jax._numpy_step import FullState, full_step, inner_step, robot_arrays, run_full, terms
from cdpr_jax._simulate import sample_params
from cdpr_jax._step import _newton_fixed, init_state
from cdpr_jax._uncertainty import measurement_error
from tests.cdpr_jax.test_montecarlo import CIRCLE, ROBOT, SETTINGS


def _batch(scale=0.01):
    """Poses `scale` m / rad around the circle's centre, rest lengths about 0.4 mm short."""
    rng = np.random.default_rng(1)
    p = np.array([0.0, 0.0, 2.0]) + scale * rng.normal(size=(5, 3))
    rot = np.stack([np.asarray(cj.rotation_from_vector(scale * rng.normal(size=3))) for _ in p])
    rho = np.linalg.norm(np.asarray(ROBOT.exit_points) - [0.0, 0.0, 2.0], axis=1)
    l0 = rho - 4e-4 + 0.01 * scale * rng.normal(size=(5, 8))
    k = 1000.0 * (1 + 0.05 * rng.uniform(-1, 1, (5, 8)))
    return p, rot, l0, k


def test_terms_equal_static_terms():
    assert not np.any(np.asarray(ROBOT.centre_of_mass))  # the NumPy step assumes it at p
    p, rot, l0, k = _batch()
    res, hess, tau = terms(*robot_arrays(ROBOT), l0, k, p, rot)
    for s in range(len(p)):
        ref = cj.static_terms(
            ROBOT, jnp.asarray(l0[s]), jnp.asarray(k[s]), cj.make_pose(p[s], rot[s])
        )
        h = np.asarray(ref.hessian)
        np.testing.assert_allclose(res[s], ref.residual, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(hess[s], 0.5 * (h + h.T), rtol=1e-12, atol=1e-7)
        np.testing.assert_allclose(tau[s], ref.tensions, rtol=1e-12, atol=1e-12)


def test_the_benchmark_step_equals_the_jax_kernel():
    """From the benchmark's start (the robot at rest at the start of the case-2 circle), every
    NumPy period gives the rest lengths of the closed-form actuator and the pose of the JAX
    kernel's fixed Newton iterations."""
    state, l0c, k = bench.numpy_start(ROBOT, CIRCLE, 3)
    l0m = state[2]  # measured at the first period and held (the P law of the benchmark)
    for i in range(3):
        p, rot, l0, v = state[0], state[1], state[2], state[3]
        state, tau = inner_step(robot_arrays(ROBOT), state, l0c, k, 100.0, 0.1, 0.001, i == 0, 2)
        l0_ref = cj.actuator_rest_length(l0, v, 100.0 * (l0c - l0m), 0.1, 0.001)
        np.testing.assert_allclose(state[2], l0_ref, rtol=0, atol=1e-15)
        for s in range(3):
            pose, terms, rnorm, conv, _ = _newton_fixed(
                ROBOT,
                jnp.asarray(state[2][s]),
                jnp.asarray(k[s]),
                cj.make_pose(p[s], rot[s]),
                2,
                1e-9,
            )
            assert bool(conv)
            np.testing.assert_allclose(state[0][s], pose.position, atol=1e-12)
            np.testing.assert_allclose(state[1][s], pose.rotation, atol=1e-12)
            np.testing.assert_allclose(tau[s], terms.tensions, atol=1e-9)


def test_the_full_numpy_step_equals_the_engine_step():
    """The benchmark's full NumPy step (errors, predictor, Newton, flags, metrics) run from the
    JAX initial states with the JAX measurement errors gives `simulate`'s poses, tensions,
    flags and run metrics to round-off: the NumPy baseline does the same work."""
    _, _, errors = bench._case2()
    sched = cj.command_schedule(ROBOT, CIRCLE, SETTINGS)
    robot_np, schedule, cfg, _, _ = bench.numpy_full_start(
        ROBOT, CIRCLE, 1, SETTINGS, schedule=sched
    )
    k = np.asarray(ROBOT.stiffness) * np.array([[1.03] * 4 + [0.98] * 4, [0.96] * 8])
    keys = [jax.random.key(7), jax.random.key(8)]
    refs = [
        cj.simulate(
            ROBOT, CIRCLE, SETTINGS, stiffness=k[s], error_model=errors, key=keys[s], schedule=sched
        )
        for s in range(2)
    ]
    start = jax.jit(lambda p: init_state(ROBOT, sched, p, errors, SETTINGS)[0])
    starts = [start(sample_params(ROBOT, SETTINGS, k[s], keys[s])) for s in range(2)]
    state0 = FullState(
        *(
            np.stack([np.asarray(getattr(st, f)) for st in starts])
            for f in (
                "position",
                "rotation",
                "l0",
                "velocity",
                "l0m_held",
                "taut",
                "increment",
                "error",
                "lengths",
            )
        )
    )

    draws = jax.jit(
        jax.vmap(
            jax.vmap(lambda key, j: measurement_error(errors, key, j, 8), (0, None)), (None, 0)
        )
    )(jnp.stack(keys), jnp.arange(SETTINGS.n_inner // cfg.ratio))

    def draw(j):
        return np.asarray(draws[j])

    state = state0
    for l in range(SETTINGS.n_inner):
        state, out = full_step(robot_np, schedule, cfg, state, k, l, draw(l // cfg.ratio))
        for s, ref in enumerate(refs):
            np.testing.assert_allclose(out["position"][s], ref.outputs.position[l], atol=1e-12)
            np.testing.assert_allclose(out["rotation"][s], ref.outputs.rotation[l], atol=1e-12)
            np.testing.assert_allclose(out["tensions"][s], ref.outputs.tensions[l], atol=1e-8)
            assert out["flags"][s] == ref.outputs.flags[l]
            assert out["converged"][s] == ref.outputs.converged[l]
    _, acc, bands, traces, _, _ = run_full(
        robot_np, schedule, cfg, state0, k, SETTINGS.n_inner, draw, chunk_steps=50
    )
    n = SETTINGS.n_inner
    for s, ref in enumerate(refs):
        mt = ref.metrics
        np.testing.assert_allclose(acc["max_pos"][s], mt["max_position_error_m"], rtol=1e-9)
        np.testing.assert_allclose(acc["sum_pos"][s] / n, mt["mean_position_error_m"], rtol=1e-9)
        np.testing.assert_allclose(
            acc["max_dev"][s], mt["max_tension_deviation_N"], rtol=1e-7, atol=1e-10
        )
        np.testing.assert_allclose(
            acc["sum_dev"][s] / (8 * n), mt["mean_tension_deviation_N"], rtol=1e-7
        )
        assert acc["flagged"][s] == mt["flagged_steps"]
        assert acc["changes"][s].sum() == mt["configuration_changes"]
    # the traced sample 0: position error and tensions at every period
    trace = np.concatenate(traces)
    np.testing.assert_allclose(trace[:, 0, 1:], refs[0].outputs.tensions, atol=1e-8)
    assert len(bands) == 2 and bands[0][0].shape == (4, 5, 9)


def test_bench_figures_have_the_documented_keys():
    fig = bench.measure(
        sample_counts=(1, 4),
        duration=0.02,
        chunk_steps=10,
        numpy_counts=(4,),
        jump_samples=4,
        numpy_sample_steps=80,
    )
    for key in (
        "device",
        "jax_version",
        "compile_s",
        "peak_rss_mb",
        "numpy_loop_sample_steps_per_s",
        "numpy_batched_sample_steps_per_s",
        "numpy_core_batched_sample_steps_per_s",
    ):
        assert key in fig
    assert set(fig["sample_steps_per_s"]) == {"1", "4"}
    assert all(v > 0 for v in fig["sample_steps_per_s"].values())
    assert fig["numpy_newton_iterations"] == cj.ControllerSettings().newton_iterations
    assert fig["ratio_vs_numpy_batched"] == fig["sample_steps_per_s"]["4"] / max(
        fig["numpy_batched_by_samples"].values()
    )
    # the headline figures: the best of the timings taken in turn, all of them listed
    assert len(fig["top_timings"]) == fig["rounds"] == 2
    assert fig["sample_steps_per_s"]["4"] == max(fig["top_timings"])
    assert fig["numpy_batched_by_samples"]["4"] == max(fig["numpy_batched_timings"]["4"])
    assert len(fig["numpy_batched_timings"]["4"]) == 2
