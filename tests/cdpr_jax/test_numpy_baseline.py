"""The NumPy baseline of the benchmark computes the same step as the JAX engine."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

import cdpr_jax as cj
from cdpr_jax import bench
from cdpr_jax._types import SampleParams
from cdpr_jax.baseline import numpy_fk as _numpy_fk
from cdpr_jax.baseline.numpy_step import (
    FullState,
    full_settings,
    full_step,
    inner_step,
    robot_arrays,
    run_full,
    terms,
)
from cdpr_jax.control.laws import inner_law
from cdpr_jax.engine.metrics import METRICS, finalize_all
from cdpr_jax.engine.simulate import _run, sample_params
from cdpr_jax.engine.step import _newton_fixed, init_state
from cdpr_jax.uncertainty.models import measurement_error
from experiments._config import build, load_config
from tests.cdpr_jax.test_montecarlo import CIRCLE, ROBOT, SETTINGS
from tests.helpers import ROBOTS, ROOT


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
            fk = _newton_fixed(
                ROBOT,
                jnp.asarray(state[2][s]),
                jnp.asarray(k[s]),
                cj.make_pose(p[s], rot[s]),
                2,
                1e-9,
            )
            assert bool(fk.converged)
            np.testing.assert_allclose(state[0][s], fk.pose.position, atol=1e-12)
            np.testing.assert_allclose(state[1][s], fk.pose.rotation, atol=1e-12)
            np.testing.assert_allclose(tau[s], fk.terms.tensions, atol=1e-9)


def _numpy_state(jax_state) -> FullState:
    return FullState(*(np.asarray(getattr(jax_state, f)) for f in FullState._fields))


def _schedule_np(schedule):
    return jax.tree_util.tree_map(np.asarray, schedule)


def test_the_full_numpy_step_equals_the_engine_step():
    """The earlier headline's reading (mm error in the feedback path, P law): the full NumPy
    step (errors, predictor, Newton, flags, metrics) run from the JAX initial states with the
    JAX measurement errors gives `simulate`'s poses, tensions, flags and run metrics to
    round-off."""
    _, _, errors = bench._case2()
    study = cj.Study(ROBOT, CIRCLE, SETTINGS, error_model=errors)
    sched = cj.command_schedule(ROBOT, CIRCLE, SETTINGS)
    robot_np = robot_arrays(ROBOT)
    cfg = full_settings(SETTINGS, errors, cj.default_gains(SETTINGS), study.thresholds)
    schedule = _schedule_np(sched)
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
        *(np.stack([np.asarray(getattr(st, f)) for st in starts]) for f in FullState._fields)
    )

    draws = jax.jit(
        jax.vmap(
            jax.vmap(lambda key, j: measurement_error(errors, key, j, 8), (0, None)), (None, 0)
        )
    )(jnp.stack(keys), jnp.arange(SETTINGS.timing.n_inner // cfg.ratio))

    def draw(j):
        return np.asarray(draws[j])

    state = state0
    for l in range(SETTINGS.timing.n_inner):
        state, out = full_step(robot_np, schedule, cfg, state, k, l, draw(l // cfg.ratio))
        for s, ref in enumerate(refs):
            np.testing.assert_allclose(out["position"][s], ref.outputs.position[l], atol=1e-12)
            np.testing.assert_allclose(out["rotation"][s], ref.outputs.rotation[l], atol=1e-12)
            np.testing.assert_allclose(out["tensions"][s], ref.outputs.tensions[l], atol=1e-8)
            assert out["flags"][s] == ref.outputs.flags[l]
            assert out["converged"][s] == ref.outputs.converged[l]
    run = run_full(
        robot_np, schedule, cfg, state0, k, SETTINGS.timing.n_inner, draw, chunk_steps=50
    )
    got = finalize_all(METRICS, run.accumulators, SETTINGS.timing.duration)
    for s, ref in enumerate(refs):
        mt = ref.metrics
        for name in ("max_position_error_m", "mean_position_error_m"):
            np.testing.assert_allclose(got[name][s], mt[name], rtol=1e-9)
        np.testing.assert_allclose(
            got["max_tension_deviation_N"][s], mt["max_tension_deviation_N"], rtol=1e-7, atol=1e-10
        )
        np.testing.assert_allclose(
            got["mean_tension_deviation_N"][s], mt["mean_tension_deviation_N"], rtol=1e-7
        )
        assert got["flagged_steps"][s] == mt["flagged_steps"]
        assert got["configuration_changes"][s] == mt["configuration_changes"]
    # the traced sample 0: position error and tensions at every period
    trace = np.concatenate(run.traces)
    np.testing.assert_allclose(trace[:, 0, 1:], refs[0].outputs.tensions, atol=1e-8)
    assert len(run.bands) == 2 and run.bands[0][0].shape == (4, 5, 9)
    assert run.rescued == 0


# The main job's reading, 8 samples x 60 periods. Tolerances: the two sides run the same
# iterations in float64 with different operation orders (einsum against sums on rows), so
# poses agree to a few 1e-15 m / rad (measured 4.4e-15 m, 3.2e-15); a tension is
# K (rho - l0) with K = 1000 N/m and 10 m cables, so 1e-15 m of rounding in rho is
# 1e-12 N (measured 5.4e-12 N).
JUMP_SAMPLES, JUMP_DURATION = 8, 0.06
POSE_TOL, TENSION_TOL = 1e-12, 1e-10


@pytest.fixture(scope="module")
def jump_reading():
    """The engine (`simulate`'s batched program) and the NumPy full step on the main job's
    reading from the same start states, stiffnesses and measurement errors."""
    study = bench.main_job_study(JUMP_DURATION)
    settings, model = study.settings, study.error_model
    n, m = JUMP_SAMPLES, study.robot.n_cables
    k = np.asarray(study.robot.stiffness) * (
        1 + np.random.default_rng(0).uniform(-0.1, 0.1, (n, m))
    )
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(3), i))(jnp.arange(n))
    law = jax.tree_util.tree_map(lambda g: jnp.full(n, g), inner_law(settings, study.gains))
    params = SampleParams(jnp.asarray(k), keys, law, jnp.zeros((n, 6)))
    sched = bench._schedule(study)
    state0, _, acc, outs = _run(
        study.robot, sched, params, settings, model, study.thresholds, False, METRICS
    )
    outs = jax.tree_util.tree_map(np.asarray, outs)
    draws = np.asarray(
        jax.vmap(
            jax.vmap(lambda key, j: measurement_error(model, key, j, m), (0, None)), (None, 0)
        )(keys, jnp.arange(settings.timing.n_inner))
    )
    cfg = full_settings(settings, model, study.gains, study.thresholds)
    robot_np, schedule = robot_arrays(study.robot), _schedule_np(sched)
    state = _numpy_state(state0)
    steps, missed = [], []
    original = _numpy_fk._more_iterations

    def counted(robot_np, l0, k, sol, ok, *args):
        missed.append(int(np.sum(~ok)))  # samples not accepted after the natural iterations
        return original(robot_np, l0, k, sol, ok, *args)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(_numpy_fk, "_more_iterations", counted)
        for l in range(settings.timing.n_inner):
            state, out = full_step(robot_np, schedule, cfg, state, k, l, draws[l])
            steps.append(out)
    run = run_full(
        robot_np,
        schedule,
        cfg,
        _numpy_state(state0),
        k,
        settings.timing.n_inner,
        lambda j: draws[j],
        chunk_steps=25,
        band_stride=10,
        trace_samples=tuple(range(n)),
    )
    metrics = finalize_all(METRICS, acc, settings.timing.duration)
    return SimpleNamespace(
        study=study,
        cfg=cfg,
        k=k,
        outs=outs,
        steps=steps,
        run=run,
        metrics=metrics,
        missed=sum(missed),
    )


def test_the_reading_jumps_and_exercises_the_solve_path(jump_reading):
    """The test problem is the reading the headline measures: the real rest lengths jump at
    every measurement (every period), cables change configuration, and some sample-solves
    are not accepted after the natural Newton iterations (the safeguarded extra iterations,
    which the comparisons then cover, run); none reaches the rescue, on either side."""
    j = jump_reading
    cfg, outs, steps, missed = j.cfg, j.outs, j.steps, j.missed
    assert missed > 0  # sample-solves that took the safeguarded extra iterations
    assert cfg.jumps and cfg.law == "velocity" and cfg.measure_every == "inner"
    l0_jump = np.abs(outs.l0_start[1:] - outs.l0_before[1:])
    assert np.all(l0_jump.max(axis=-1) > 1e-5)  # every period, every sample: > 10 um
    assert np.any(outs.event_direction != 0)
    assert np.all(outs.converged)
    assert not outs.rescued.any() and not any(s["rescued"].any() for s in steps)


def test_the_numpy_jump_reading_equals_the_engine(jump_reading):
    """Period by period, every sample: the NumPy full step of the main job's reading gives
    the engine's poses, tensions, configurations, events, slack times, flags and convergence
    (the jump solve with its tangent predictor, the extra iterations and the period's solve:
    the same solve path)."""
    outs, steps = jump_reading.outs, jump_reading.steps
    for l, out in enumerate(steps):
        at = f"period {l}"
        np.testing.assert_allclose(
            out["position"], outs.position[l], rtol=0, atol=POSE_TOL, err_msg=at
        )
        np.testing.assert_allclose(
            out["rotation"], outs.rotation[l], rtol=0, atol=POSE_TOL, err_msg=at
        )
        np.testing.assert_allclose(
            out["tensions"], outs.tensions[l], rtol=0, atol=TENSION_TOL, err_msg=at
        )
        np.testing.assert_array_equal(out["taut"], outs.taut[l], err_msg=at)
        np.testing.assert_array_equal(out["event_direction"], outs.event_direction[l], err_msg=at)
        np.testing.assert_allclose(
            out["event_time"], outs.event_time[l], rtol=0, atol=1e-12, err_msg=at
        )
        np.testing.assert_allclose(
            out["slack_time"], outs.slack_time[l], rtol=0, atol=1e-12, err_msg=at
        )
        np.testing.assert_array_equal(out["flags"], outs.flags[l], err_msg=at)
        np.testing.assert_array_equal(out["converged"], outs.converged[l], err_msg=at)
        np.testing.assert_allclose(
            out["l0_start"], outs.l0_start[l], rtol=0, atol=1e-15, err_msg=at
        )
        np.testing.assert_allclose(out["order"], outs.order[l], rtol=1e-12, atol=1e-15, err_msg=at)
        np.testing.assert_array_equal(out["loss_reason"], outs.loss_reason[l], err_msg=at)
    assert np.any(outs.flags != 0)  # some periods are flagged (configuration changes)


def test_the_numpy_jump_reading_metrics_equal_the_engine(jump_reading):
    """The run metrics, bands and traces of `run_full` equal the engine's accumulators."""
    j = jump_reading
    study, outs, run, mt = j.study, j.outs, j.run, j.metrics
    got = finalize_all(METRICS, run.accumulators, study.settings.timing.duration)
    close = dict(rtol=0, atol=POSE_TOL)
    for name in ("position_error_m", "orientation_error_rad"):
        for kind in ("max", "mean"):
            np.testing.assert_allclose(got[f"{kind}_{name}"], mt[f"{kind}_{name}"], **close)
    tclose = dict(rtol=0, atol=TENSION_TOL)
    for name in (
        "max_tension_deviation_N",
        "mean_tension_deviation_N",
        "max_tension_deviation_per_cable_N",
    ):
        np.testing.assert_allclose(got[name], mt[name], **tclose)
    np.testing.assert_allclose(got["slack_fraction"], mt["slack_fraction"], rtol=0, atol=1e-12)
    for name in (
        "configuration_changes_per_cable",
        "flagged_steps",
        "not_converged_steps",
        "lost_steps",
    ):
        np.testing.assert_array_equal(got[name], mt[name])
    assert run.flagged == int(np.sum(outs.flags != 0)) and run.rescued == 0
    # every sample traced: the position error and tensions of every period
    trace = np.concatenate(run.traces)
    np.testing.assert_allclose(trace[:, :, 0], outs.position_error, rtol=0, atol=POSE_TOL)
    np.testing.assert_allclose(trace[:, :, 1:], outs.tensions, rtol=0, atol=TENSION_TOL)


def test_the_numpy_rescue_reaches_the_engines_equilibria_after_the_jumps(jump_reading):
    """The baseline's simpler rescue (the continuation along the rest lengths by safeguarded
    iterations) reaches, after every jump of the test problem, the equilibrium the engine's
    fast path found there. With no extra iterations, every sample-jump the natural Newton
    iterations do not settle goes to it."""
    j = jump_reading
    outs, cfg = j.outs, j.cfg
    n_l, n = outs.position.shape[:2]
    # the jumps at the start of periods 1 .. L-1, all samples in one batch
    flat = lambda x: x[1:].reshape((n_l - 1) * n, *x.shape[2:])  # noqa: E731
    prev = lambda x: x[:-1].reshape((n_l - 1) * n, *x.shape[2:])  # noqa: E731
    k = np.tile(j.k, (n_l - 1, 1))
    common = dict(
        newton_iterations=cfg.newton_iterations,
        tol=cfg.newton_tol,
        radius=cfg.branch_radius,
        jump_pieces=cfg.jump_pieces,
        jump_from=(flat(outs.l0_before), prev(outs.taut)),
    )
    args = (robot_arrays(j.study.robot), flat(outs.l0_start), k, prev(outs.position))
    with np.errstate(all="ignore"):
        sol, _, _, rescued = _numpy_fk.solve(
            *args, prev(outs.rotation), newton_extra_iterations=0, **common
        )
    assert rescued.sum() >= 10  # sample-jumps that went to the rescue
    assert sol.converged.all()
    engine = flat(outs.start.position), flat(outs.start.rotation)
    # both are equilibria to newton_tol: they differ by at most about the residuals over the
    # smallest stiffness eigenvalue there (x 2 for the second-order terms)
    res, hess, _ = _numpy_fk.terms(args[0], args[1], k, *engine)
    lam = np.linalg.eigvalsh(hess)[:, 0]
    bound = 2.0 * (sol.residual + np.linalg.norm(res, axis=1)) / lam
    assert np.all(lam > 0)
    dist = np.linalg.norm(sol.position - engine[0], axis=1)
    assert np.all(dist[rescued] <= bound[rescued]), (dist[rescued].max(), bound[rescued].min())
    # the samples the natural iteration settled took the engine's path exactly
    np.testing.assert_allclose(sol.position[~rescued], engine[0][~rescued], rtol=0, atol=POSE_TOL)


def test_main_job_values_equal_the_shipped_config():
    """The bench builds the main job's study from values copied into it (it must run from an
    installed package): they are those of configs/study_case2_quick.yaml and its robot."""
    config = load_config(ROOT / "configs" / "study_case2_quick.yaml", workspace=False)
    b = build(config)
    study = bench.main_job_study()
    robot_file = yaml.safe_load((ROBOTS / "cogiro_paper.yaml").read_text())
    assert bench.COGIRO_PAPER == robot_file
    fields = ("exit_points", "platform_points", "mass", "centre_of_mass", "gravity")
    for field in fields + ("tension_min", "tension_max"):
        np.testing.assert_array_equal(getattr(study.robot, field), getattr(b.robot, field))
    np.testing.assert_array_equal(study.robot.stiffness, b.robot.stiffness)
    assert study.settings == b.settings
    assert study.stiffness_model == b.stiffness_model
    assert study.error_model == b.error_model
    assert study.thresholds == b.thresholds
    assert study.gains == b.gains
    np.testing.assert_array_equal(study.stiffness_assumed, b.stiffness_assumed)
    assert not b.pose_error_model.active and not study.initial_pose_error.active
    t = np.linspace(0.0, 60.0, 241)
    np.testing.assert_array_equal(study.trajectory.position(t), b.trajectory.position(t))
    np.testing.assert_array_equal(study.trajectory.rotation(t), b.trajectory.rotation(t))
    mc = config.montecarlo
    assert bench.MAIN_JOB_RUN == {
        "chunk_steps": mc.chunk_steps,
        "trace_samples": tuple(mc.trace_samples),
        "record_capacity": mc.record_capacity,
        "band_stride": mc.band_stride,
    }
    assert study.settings.replace(duration=0.5) == bench.main_job_study(0.5).settings


@pytest.mark.slow  # runs `cdpr-mc bench` itself (about 80 s of compilation on 2 cores)
def test_bench_figures_have_the_documented_keys():
    fig = bench.measure(
        sample_counts=(4,),
        duration=0.02,
        chunk_steps=10,
        numpy_counts=(4,),
        jump_samples=0,  # that row's program (a jump solve) compiles for a minute: left out
        numpy_sample_steps=80,
        headline_counts=(4,),
        headline_duration=0.02,
    )
    for key in (
        "device",
        "platform",
        "jax_version",
        "compile_s",
        "headline_compile_s",
        "peak_rss_mb",
        "numpy_loop_sample_steps_per_s",
        "numpy_batched_sample_steps_per_s",
        "numpy_core_batched_sample_steps_per_s",
        "headline_numpy_loop_sample_steps_per_s",
        "headline_ratio_vs_numpy_loop",
    ):
        assert key in fig
    # the headline: the main job's reading, JAX and batched NumPy at the same counts
    assert "study_case2_quick" in fig["headline_reading"] and "cm" in fig["headline_reading"]
    assert fig["headline_steps_per_sample"] == fig["headline_numpy_steps_per_sample"] == 20
    assert set(fig["headline_sample_steps_per_s"]) == {"4"}
    assert set(fig["headline_numpy_batched_by_samples"]) == {"4"}
    assert fig["headline_sample_steps_per_s"]["4"] == max(fig["headline_timings"]["4"])
    assert len(fig["headline_timings"]["4"]) == len(fig["headline_numpy_batched_timings"]["4"])
    assert fig["headline_ratio_vs_numpy_batched"] == (
        fig["headline_sample_steps_per_s"]["4"] / fig["headline_numpy_batched_by_samples"]["4"]
    )
    assert fig["headline_ratio_by_samples"]["4"] == fig["headline_ratio_vs_numpy_batched"]
    assert set(fig["headline_jax_rescued_sample_periods"]) == {"4"}
    assert set(fig["headline_numpy_rescued_sample_solves"]) == {"4"}
    # the further rows: the earlier reading
    assert "mm" in fig["case"] and "cm" in fig["jump_reading"]
    assert fig["jump_reading_sample_steps_per_s"] is None  # not run here
    assert set(fig["sample_steps_per_s"]) == {"4"}
    assert all(v > 0 for v in fig["sample_steps_per_s"].values())
    assert fig["numpy_newton_iterations"] == cj.ControllerSettings().solver.newton_iterations
    assert fig["ratio_vs_numpy_batched"] == fig["sample_steps_per_s"]["4"] / max(
        fig["numpy_batched_by_samples"].values()
    )
    # the figures of the ratios: the best of the timings taken in turn, all of them listed
    assert len(fig["top_timings"]) == fig["rounds"] == 2
    assert fig["sample_steps_per_s"]["4"] == max(fig["top_timings"])
    assert fig["numpy_batched_by_samples"]["4"] == max(fig["numpy_batched_timings"]["4"])
    assert len(fig["numpy_batched_timings"]["4"]) == 2
