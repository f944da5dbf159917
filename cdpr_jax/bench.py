"""`cdpr-mc bench`: throughput of the full two-loop step, JAX against NumPy.

The headline is the main job's reading: the study of configs/study_case2_quick.yaml (the
README's main command: case 2, l0 error U[-0.01, 0.1] cm drawn fresh at every measurement
between encoder and cable, the "velocity" law measured every inner period, K = 1000 N/m
+-10 %), whose real rest lengths jump at every inner period, so that every period solves the
equilibrium after a jump (tangent predictor, Newton, safeguarded extra iterations for the
samples that missed, the rescue) before the period's own solve. It is timed over the first
`headline_duration` s of that study at 1024 and 8192 samples, beside the same reading in
NumPy (`cdpr_jax.baseline.numpy_step.run_full`: the same jump handling and solve path; only the rare
rescue is simpler, and the sample-solves that reach it are counted on both sides), batched
over the samples at 1024 and 8192 samples and one sample at a time (the per-sample loop).
The figures of the headline ratio are taken in turn, `rounds` times each (JAX at each count,
then NumPy at each count), each keeping its best; every timing is printed.

Further rows, labelled with their readings: the earlier headline (l0 error U[-0.01, 0.1] mm
fresh in the feedback path, where the real rest lengths never jump; the P law measured every
high-level period; K +-5 %; the first 2 s of a 10 s circle) at 1, 1024 and 8192 samples with
its NumPy baselines (loop, batched full step, batched core step), and the same study with the
error in cm at the encoder (jumps at every high-level period) at 1024 samples. Also the
compile time and the peak resident memory.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import resource
import sys
import time

import numpy as np

from ._xla_flags import cpu_model

__all__ = ["main", "measure", "main_job_study", "positive_ints", "MAIN_JOB_RUN", "COGIRO_PAPER"]

# The robot of the main job: the values of configs/robots/cogiro_paper.yaml (the seed paper's
# CoGiRo variant), copied so that the bench runs from an installed package;
# tests/cdpr_jax/test_numpy_baseline.py checks that they equal the shipped file.
COGIRO_PAPER = {
    "name": "CoGiRo (paper variant)",
    "exit_points": [
        [-7.1775, -5.4361, 5.3911],
        [-7.4594, -5.1504, 5.3999],
        [-7.3911, 5.1940, 5.3976],
        [-7.1026, 5.4753, 5.4094],
        [7.2398, 5.3759, 5.4093],
        [7.5208, 5.0851, 5.4200],
        [7.4461, -5.2539, 5.3874],
        [7.1608, -5.5342, 5.3973],
    ],
    "platform_points": [
        [0.5032, -0.4928, 0.0],
        [-0.5097, 0.3508, 0.9976],
        [-0.5032, -0.2700, 0.0],
        [0.4960, 0.3561, 0.9996],
        [-0.5032, 0.4928, 0.0],
        [0.4998, -0.3404, 0.9991],
        [0.5021, 0.2750, -0.0007],
        [-0.5045, -0.3463, 0.9976],
    ],
    "mass": 0.10193679918450561,
    "centre_of_mass": [0.0, 0.0, 0.0],
    "gravity": 9.81,
    "stiffness": 1000.0,
    "tension_min": 0.0,
    "tension_max": math.inf,
}

# The run arguments of the main job (configs/study_case2_quick.yaml, `montecarlo`), less its
# sample count and seed: the headline runs the engine as the main job does.
MAIN_JOB_RUN = {
    "chunk_steps": 500,
    "trace_samples": (0, 1, 2),
    "record_capacity": 1000,
    "band_stride": 10,
}


def positive_ints(text: str) -> list[int]:
    """The `type` of a benchmark script's list option: "128,256,512" -> [128, 256, 512].
    Anything else (a word, an empty item, 0 or a negative count) is refused by argparse with
    the option's name and this message, instead of a traceback."""
    try:
        values = [int(item) for item in text.split(",")]
    except ValueError:
        values = []
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(
            f"need positive integers separated by commas (as 1,2,4), got {text!r}"
        )
    return values


def _robot():
    import cdpr_jax as cj

    return cj.robot_from_dict(COGIRO_PAPER, origin="cogiro_paper")


def main_job_study(duration: float | None = None):
    """The `Study` of configs/study_case2_quick.yaml, from its values copied here (the bench
    must run from an installed package, without the configs/ folder; a test checks them
    against the shipped file): its robot, circle, controller, stiffness and error models,
    gains and flag thresholds. `duration` s replaces its 3 s (a multiple of dt1)."""
    import cdpr_jax as cj

    traj = cj.Circle(
        centre=(0.0, 0.0, 2.0), radius=1.0, period=60.0, time_law="quintic", revolutions=1.0
    )
    settings = cj.ControllerSettings.build(
        dt1=0.005,
        dt2=0.001,
        duration=3.0 if duration is None else duration,
        look_ahead=2,
        law="velocity",
        measure_every="inner",
        time_constant=0.1,
        tau_min=0.0,
        locate_events=False,
    )
    kp, _ = cj.default_gains(settings)
    return cj.Study(
        _robot(),
        traj,
        settings,
        cj.stiffness_model("uniform_pct", fraction=0.1),
        cj.MeasurementErrorModel(
            "uniform", low=-0.01, high=0.1, unit="cm", mode="fresh", location="encoder"
        ),
        gains=(kp, 2.0),
        thresholds=cj.FlagThresholds(near_slack_tension=1e-3, near_slack_gap=1e-6, condition=1e8),
        stiffness_assumed=np.full(8, 1000.0),
    )


def _earlier_study(duration: float):
    """The earlier headline's study: case 2 on a 10 s circle, K +-5 %, l0 error
    U[-0.01, 0.1] mm fresh in the feedback path, the P law (defaults of the controller)."""
    import cdpr_jax as cj

    traj = cj.Circle(centre=(0.0, 0.0, 2.0), radius=1.0, period=10.0, time_law="quintic")
    errors = cj.MeasurementErrorModel(
        distribution="uniform", low=-0.01, high=0.1, unit="mm", mode="fresh"
    )
    settings = cj.ControllerSettings.build(duration=duration, locate_events=False)
    return cj.Study(
        _robot(), traj, settings, cj.stiffness_model("uniform_pct", fraction=0.05), errors
    )


def _case2():
    """Robot, circle and error model of the earlier headline (`_earlier_study`)."""
    study = _earlier_study(2.0)
    return study.robot, study.trajectory, study.error_model


def numpy_start(robot, traj, n_samples, seed=0):
    """The start of the core NumPy step: the robot at rest at the start of the case-2 circle
    (equilibrium of the initial rest lengths), per-sample stiffness +-5 %, and the command of
    the first high-level period. Returns (state, l0c, k) as NumPy arrays."""
    import cdpr_jax as cj

    settings = cj.ControllerSettings.build(duration=0.01)
    schedule = cj.command_schedule(robot, traj, settings)
    l0 = np.asarray(schedule.initial_l0)
    start = cj.make_pose(schedule.desired_position[0], schedule.desired_rotation[0])
    eq = cj.solve_equilibrium(robot, schedule.initial_l0, start)
    if not bool(eq.converged):
        raise RuntimeError("NumPy baseline: no equilibrium at the start of the trajectory")
    rng = np.random.default_rng(seed)
    m = l0.shape[0]
    k = np.asarray(robot.stiffness) * (1 + rng.uniform(-0.05, 0.05, (n_samples, m)))
    p0 = np.tile(np.asarray(eq.position), (n_samples, 1))
    rot0 = np.tile(np.asarray(eq.rotation), (n_samples, 1, 1))
    l0s = np.tile(l0, (n_samples, 1))
    state = (p0, rot0, l0s, np.zeros_like(l0s), l0s)
    return state, np.tile(np.asarray(schedule.l0c[0]), (n_samples, 1)), k


def numpy_error_draws(model, n_samples, m, seed=0):
    """draw(j): the (S, m) m errors of measurement j for the NumPy baseline, drawn with
    NumPy's generator from the error model (uniform or normal; zeros for "none"; one draw for
    every j in "bias" mode). Measurement 0 is drawn once (the start state holds it, and the
    first period measures it again, as the engine's fold_in(key, 0) does)."""
    rng = np.random.default_rng(seed)
    scale = model.scale

    def fresh():
        if model.distribution == "none":
            return np.zeros((n_samples, m))
        if model.distribution == "uniform":
            return rng.uniform(model.low * scale, model.high * scale, (n_samples, m))
        return scale * (model.mean + model.std * rng.standard_normal((n_samples, m)))

    first = fresh()

    def draw(j):
        return first if j == 0 or model.mode == "bias" else fresh()

    return draw


def numpy_full_start(study, n_samples, seed=0, schedule=None):
    """The start of the full NumPy step (`cdpr_jax.baseline.numpy_step.run_full`) of a `Study`: the
    actuators at rest on the initial rest lengths, every sample's platform in the equilibrium
    of its own stiffness (by 10 NumPy Newton iterations from the desired first pose, else up
    to 60 safeguarded ones with a trust region of 5 cm) with the real rest lengths of its
    first measurement, as the JAX engine starts. The stiffness model
    must be "nominal" or "uniform_pct". `schedule`: the study's `command_schedule`, if
    already computed. Returns (robot_np, schedule as NumPy arrays, cfg, state, k, draw) with
    draw(j) the errors of measurement j (`numpy_error_draws`)."""
    import jax

    import cdpr_jax as cj
    from cdpr_jax.baseline import numpy_fk as _numpy_fk
    from cdpr_jax.baseline.numpy_step import FullState, full_settings, robot_arrays

    settings, model = study.settings, study.error_model
    if schedule is None:
        schedule = cj.command_schedule(
            study.robot, study.trajectory, settings, study.stiffness_assumed
        )
    schedule = jax.tree_util.tree_map(np.asarray, schedule)
    robot_np = robot_arrays(study.robot)
    rng = np.random.default_rng(seed)
    m = study.robot.n_cables
    nominal = np.broadcast_to(
        np.asarray(
            study.robot.stiffness if study.stiffness_assumed is None else study.stiffness_assumed
        ),
        (m,),
    )
    sm = study.stiffness_model
    if sm.kind == "uniform_pct":
        k = nominal * (1 + rng.uniform(-sm.fraction, sm.fraction, (n_samples, m)))
    elif sm.kind == "nominal":
        k = np.tile(nominal, (n_samples, 1))
    else:
        raise ValueError(
            "stiffness_model.kind: the NumPy baseline draws 'nominal' or 'uniform_pct',"
            f" not {sm.kind!r}"
        )
    draw = numpy_error_draws(model, n_samples, m, seed + 1)
    e0 = draw(0)
    l0 = np.tile(schedule.initial_l0, (n_samples, 1))
    l0_real = l0 - e0 if model.location == "encoder" else l0
    p = np.tile(schedule.desired_position[0], (n_samples, 1))
    rot = np.tile(schedule.desired_rotation[0], (n_samples, 1, 1))
    eq = _numpy_fk.equilibrium(robot_np, l0_real, k, p, rot, settings.solver.newton_tol)
    if not eq.converged.all():
        raise RuntimeError("NumPy baseline: no start equilibrium for some sample")
    cfg = full_settings(settings, model, study.gains, study.thresholds)
    zeros = np.zeros_like(l0)
    increment = np.zeros((n_samples, 6))
    if cfg.jumps:  # the first jump's tangent predictor, as the engine's start state
        factor = _numpy_fk.factor_at(robot_np, l0_real, k, eq.position, eq.rotation)
    else:
        factor = np.zeros((n_samples, 21))
    state = FullState(
        eq.position, eq.rotation, l0, zeros, l0, zeros, eq.taut, increment, e0, eq.lengths, factor
    )
    return robot_np, schedule, cfg, state, k, draw


def _numpy_full_rate(study, schedule, n_samples, n_steps, batched, repeats=2):
    """Best of `repeats` timings of the full NumPy step (`run_full`: the engine's step and
    reductions for the study's reading, its errors drawn with NumPy's generator), as
    (sample-steps per s, sample-solves sent to the rescue in the best timing). `batched`
    False: one sample at a time (the per-sample loop). `study.settings` (and its `schedule`):
    at least `n_steps` inner periods long."""
    from cdpr_jax.baseline.numpy_step import FullState, run_full

    robot_np, schedule, cfg, state0, k, _ = numpy_full_start(study, n_samples, schedule=schedule)
    m = k.shape[1]
    band = min(10, n_steps)
    best, rescued = 0.0, 0
    for rep in range(repeats):
        t0 = time.perf_counter()
        if batched:
            draw = numpy_error_draws(study.error_model, n_samples, m, rep + 1)
            resc = run_full(
                robot_np, schedule, cfg, state0, k, n_steps, draw, band_stride=band
            ).rescued
        else:
            resc = 0
            for s in range(n_samples):
                draw = numpy_error_draws(study.error_model, 1, m, 1000 * rep + s + 1)
                resc += run_full(
                    robot_np,
                    schedule,
                    cfg,
                    FullState(*(x[s : s + 1] for x in state0)),
                    k[s : s + 1],
                    n_steps,
                    draw,
                    band_stride=band,
                ).rescued
        rate = n_samples * n_steps / (time.perf_counter() - t0)
        if rate > best:
            best, rescued = rate, resc
    return best, rescued


def _numpy_rate(robot, traj, n_samples, n_steps, batched, n_newton, repeats=2):
    """Best of `repeats` timings of the core NumPy step (`inner_step`: the same Newton
    iteration count as the JAX kernel, the P law with Kp = 100 1/s, U = 0.1 s, dt2 = 1 ms,
    no measurement error, no metrics or flags), sample-steps per s."""
    from cdpr_jax.baseline.numpy_step import inner_step, robot_arrays

    robot_np = robot_arrays(robot)
    state0, l0c, k = numpy_start(robot, traj, n_samples)
    best = 0.0
    for _ in range(repeats):
        state = state0
        t0 = time.perf_counter()
        if batched:
            for i in range(n_steps):
                state, _ = inner_step(
                    robot_np, state, l0c, k, 100.0, 0.1, 0.001, i % 5 == 0, n_newton
                )
        else:
            for s in range(n_samples):
                st = tuple(x[s : s + 1] for x in state)
                for i in range(n_steps):
                    st, _ = inner_step(
                        robot_np,
                        st,
                        l0c[s : s + 1],
                        k[s : s + 1],
                        100.0,
                        0.1,
                        0.001,
                        i % 5 == 0,
                        n_newton,
                    )
        best = max(best, n_samples * n_steps / (time.perf_counter() - t0))
    return best


def _run(study, n, seed, run_kw):
    import jax

    import cdpr_jax as cj

    t0 = time.perf_counter()
    res = cj.run_montecarlo(study, n, jax.random.key(seed), progress=False, **run_kw)
    return n * study.settings.timing.n_inner / (time.perf_counter() - t0), res


def _timed(study, n, run_kw) -> float:
    return _run(study, n, 1, run_kw)[0]


def _describe(study, label):
    s, e = study.settings, study.error_model
    law = "P law" if s.laws.law == "proportional" else f"{s.laws.law} law"
    every = "every inner period" if s.laws.measure_every == "inner" else "every high-level period"
    where = "at the encoder" if e.location == "encoder" else "in the feedback path"
    return (
        f"{label}: l0 error U[{e.low:g}, {e.high:g}] {e.unit} {e.mode} {where}, {law} measured"
        f" {every}, K +-{100 * study.stiffness_model.fraction:g} %, the first "
        f"{s.timing.duration:g} s of the {study.trajectory.period:g} s circle"
    )


def measure(
    sample_counts=(1, 1024, 8192),
    duration=2.0,
    chunk_steps=250,
    numpy_counts=(1024, 8192),
    jump_samples=1024,
    numpy_sample_steps=20480,
    rounds=2,
    headline_counts=(1024, 8192),
    headline_duration=0.5,
    headline_numpy_steps=None,
) -> dict:
    """Run the benchmark and return its figures (see the module docstring).

    The headline: the main job's reading (`main_job_study`) over `headline_duration` s, run
    with the main job's arguments (`MAIN_JOB_RUN`), JAX at each of `headline_counts` and
    batched NumPy at the same counts over the same periods (or the first
    `headline_numpy_steps`), taken in turn
    `rounds` times (JAX at every count, then NumPy at every count), each figure the best of
    its timings; the per-sample NumPy loop (4 samples, 20 periods) once. Each JAX count runs
    once before its timings (the compile, and the caches of the setup).

    Further rows: the earlier headline's reading (`_earlier_study`) over `duration` s for
    each of `sample_counts` (one timing each, the largest count best of `rounds` in turn with
    its batched NumPy full step at each of `numpy_counts`, about `numpy_sample_steps`
    sample-steps per timing), the NumPy loop and core step; the same study with the error in
    cm at the encoder at `jump_samples` (0: not run, its figure None)."""
    import jax

    if rounds < 1:
        raise ValueError(f"rounds: must be >= 1, got {rounds}")
    # ---------------------------------------------------------------- the headline
    main = main_job_study(headline_duration)
    head_compile_s = None
    for n in headline_counts:
        _, first = _run(main, n, 0, MAIN_JOB_RUN)  # compiles; the caches of the setup
        if head_compile_s is None:
            head_compile_s = first.timings["compile_s"]
    ms = main.settings
    np_steps = ms.timing.n_inner if headline_numpy_steps is None else headline_numpy_steps
    np_duration = math.ceil(np_steps / ms.timing.ratio) * ms.timing.dt1  # a multiple of dt1
    main_np = dataclasses.replace(main, settings=ms.replace(duration=np_duration))
    main_schedule = _schedule(main_np)
    head_timings = {str(n): [] for n in headline_counts}
    head_np_timings = {str(n): [] for n in headline_counts}
    head_rescued, head_np_rescued = {}, {}
    for _ in range(rounds):
        for n in headline_counts:
            rate, res = _run(main, n, 1, MAIN_JOB_RUN)
            head_timings[str(n)].append(rate)
            head_rescued[str(n)] = int(res.flag_counts["rescued_steps"])
        for n in headline_counts:
            rate, resc = _numpy_full_rate(main_np, main_schedule, n, np_steps, True, repeats=1)
            head_np_timings[str(n)].append(rate)
            head_np_rescued[str(n)] = resc
    head = {n: max(v) for n, v in head_timings.items()}
    head_np = {n: max(v) for n, v in head_np_timings.items()}
    head_loop, _ = _numpy_full_rate(main_np, main_schedule, 4, 20, False, repeats=1)
    head_top = str(max(headline_counts))
    # ---------------------------------------------------------------- further rows
    study = _earlier_study(duration)
    robot, traj = study.robot, study.trajectory
    settings = study.settings
    run_kw = {"chunk_steps": chunk_steps}
    rates, compile_s = {}, None
    top = max(sample_counts)
    for n in sample_counts:
        # a first run compiles (its first chunk is the compile figure); a later one, with
        # other samples, is timed on the wall clock, setup included (command schedule,
        # sampling, initial states); the largest count's timings come below
        _, first = _run(study, n, 0, run_kw)
        if compile_s is None:
            compile_s = first.timings["compile_s"]
        if n != top:
            rates[str(n)] = _timed(study, n, run_kw)
    # the same study with the error at the encoder in cm: a jump at every measurement
    jump_study = dataclasses.replace(
        study, error_model=dataclasses.replace(study.error_model, unit="cm", location="encoder")
    )
    jump_rate = None
    if jump_samples:
        _run(jump_study, jump_samples, 0, run_kw)
        jump_rate = _timed(jump_study, jump_samples, run_kw)
    n_newton = settings.solver.newton_iterations
    full_steps = {n: max(20, numpy_sample_steps // n) for n in numpy_counts}
    np_study = dataclasses.replace(
        study,
        settings=settings.replace(duration=max(50, *full_steps.values()) * settings.timing.dt2),
    )
    np_schedule = _schedule(np_study)
    top_timings, numpy_timings = [], {str(n): [] for n in numpy_counts}
    for _ in range(rounds):
        top_timings.append(_timed(study, top, run_kw))
        for n, steps in full_steps.items():
            numpy_timings[str(n)].append(
                _numpy_full_rate(np_study, np_schedule, n, steps, batched=True, repeats=1)[0]
            )
    rates[str(top)] = max(top_timings)
    rates = {str(n): rates[str(n)] for n in sample_counts}
    batched_by_n = {n: max(v) for n, v in numpy_timings.items()}
    batched = max(batched_by_n.values())  # the strongest NumPy figure
    loop, _ = _numpy_full_rate(np_study, np_schedule, 4, 50, batched=False)
    core_loop = _numpy_rate(robot, traj, 4, 50, batched=False, n_newton=n_newton)
    core_by_n = {
        str(n): _numpy_rate(
            robot, traj, n, max(2, numpy_sample_steps // n), batched=True, n_newton=n_newton
        )
        for n in numpy_counts
    }
    core = max(core_by_n.values())
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    top_rate = rates[str(top)]
    return {
        "device": str(jax.devices()[0].device_kind) + f" x{jax.local_device_count()}",
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "platform": cpu_model(),
        "jax_version": jax.__version__,
        "numpy_version": np.__version__,
        # the headline: the main job's reading
        "headline_reading": _describe(
            main, "the main job's reading (configs/study_case2_quick.yaml)"
        )
        + f", run as the main job ({_run_words()})",
        "headline_steps_per_sample": main.settings.timing.n_inner,
        "headline_sample_steps_per_s": head,
        "headline_timings": head_timings,
        "headline_numpy_steps_per_sample": np_steps,
        "headline_numpy_batched_by_samples": head_np,
        "headline_numpy_batched_timings": head_np_timings,
        "headline_numpy_loop_sample_steps_per_s": head_loop,
        "headline_ratio_vs_numpy_batched": head[head_top] / max(head_np.values()),
        "headline_ratio_by_samples": {n: head[n] / head_np[n] for n in head},
        "headline_ratio_vs_numpy_loop": head[head_top] / head_loop,
        "headline_jax_rescued_sample_periods": head_rescued,
        "headline_numpy_rescued_sample_solves": head_np_rescued,
        "headline_compile_s": head_compile_s,
        "rounds": rounds,
        # further rows: the earlier headline's reading
        "case": _describe(study, "the earlier headline's reading (the real l0 never jumps)"),
        "steps_per_sample": settings.timing.n_inner,
        "sample_steps_per_s": rates,
        "jump_reading": _describe(jump_study, "the same with the error at the encoder in cm"),
        "jump_reading_samples": jump_samples,
        "jump_reading_sample_steps_per_s": jump_rate,
        "numpy_loop_sample_steps_per_s": loop,
        "numpy_batched_sample_steps_per_s": batched,
        "numpy_batched_by_samples": batched_by_n,
        "top_timings": top_timings,
        "numpy_batched_timings": numpy_timings,
        "numpy_newton_iterations": n_newton,
        "numpy_core_loop_sample_steps_per_s": core_loop,
        "numpy_core_batched_sample_steps_per_s": core,
        "numpy_core_batched_by_samples": core_by_n,
        "ratio_vs_numpy_loop": top_rate / loop,
        "ratio_vs_numpy_batched": top_rate / batched,
        "ratio_vs_numpy_core_batched": top_rate / core,
        "compile_s": compile_s,
        "peak_rss_mb": peak_mb,
    }


def _run_words():
    kw = MAIN_JOB_RUN
    return (
        f"chunks of {kw['chunk_steps']} periods, bands every {kw['band_stride']},"
        f" {len(kw['trace_samples'])} traced samples, {kw['record_capacity']} records"
    )


def _schedule(study):
    import cdpr_jax as cj

    return cj.command_schedule(
        study.robot, study.trajectory, study.settings, study.stiffness_assumed
    )


def _list(values):
    return ", ".join(f"{r:.4g}" for r in values)


def main(json_output: bool = False) -> int:
    """Print the figures (`--json`: one JSON object). Run it before anything else computes with
    JAX in the process, so that the CPU is split into one XLA host device per core."""
    from cdpr_jax._xla_flags import use_host_devices

    use_host_devices()
    fig = measure()
    if json_output:
        print(json.dumps(fig, indent=2))
        return 0
    print("cdpr-jax benchmark")
    print(
        f"  device {fig['device']} ({fig['platform']}), jax {fig['jax_version']}, "
        f"numpy {fig['numpy_version']}"
    )
    print(f"headline, {fig['headline_reading']}; {fig['headline_steps_per_sample']} periods:")
    for n, r in fig["headline_sample_steps_per_s"].items():
        print(
            f"  JAX, {n:>5} samples: {r:12.4g} sample-steps/s (timings "
            f"{_list(fig['headline_timings'][n])}; sample-periods rescued "
            f"{fig['headline_jax_rescued_sample_periods'][n]})"
        )
    for n, r in fig["headline_numpy_batched_by_samples"].items():
        print(
            f"  NumPy batched, same reading, {n:>5} samples x "
            f"{fig['headline_numpy_steps_per_sample']} periods: {r:12.4g} sample-steps/s "
            f"(timings {_list(fig['headline_numpy_batched_timings'][n])}; sample-solves "
            f"rescued {fig['headline_numpy_rescued_sample_solves'][n]})"
        )
    print(
        f"  NumPy per-sample loop, same reading, 4 samples x 20 periods: "
        f"{fig['headline_numpy_loop_sample_steps_per_s']:.4g} sample-steps/s"
    )
    top = max(fig["headline_sample_steps_per_s"], key=int)
    print(
        f"  headline ratio, JAX at {top} samples: x{fig['headline_ratio_vs_numpy_batched']:.1f}"
        " vs the best batched NumPy (at equal counts: "
        + ", ".join(f"{n}: x{r:.1f}" for n, r in fig["headline_ratio_by_samples"].items())
        + f"), x{fig['headline_ratio_vs_numpy_loop']:.0f} vs the loop; best of "
        f"{fig['rounds']} timings in turn"
    )
    print(f"further rows, {fig['case']}; {fig['steps_per_sample']} periods:")
    for n, r in fig["sample_steps_per_s"].items():
        print(f"  JAX, {n:>5} samples: {r:12.4g} sample-steps/s")
    print(
        f"  NumPy per-sample loop, 4 samples: {fig['numpy_loop_sample_steps_per_s']:12.4g}"
        " sample-steps/s"
    )
    for n, r in fig["numpy_batched_by_samples"].items():
        print(f"  NumPy batched, {n:>5} samples: {r:12.4g} sample-steps/s")
    print(
        f"  NumPy core step only (actuator + Newton): loop, 4 samples "
        f"{fig['numpy_core_loop_sample_steps_per_s']:.4g}, batched "
        + ", ".join(
            f"{n} samples: {r:.4g}" for n, r in fig["numpy_core_batched_by_samples"].items()
        )
    )
    top = max(fig["sample_steps_per_s"], key=int)
    print(
        f"  ratios, JAX at {top} samples: x{fig['ratio_vs_numpy_loop']:.0f} vs loop, "
        f"x{fig['ratio_vs_numpy_batched']:.1f} vs the best batched NumPy "
        f"(x{fig['ratio_vs_numpy_core_batched']:.1f} vs its core step); best of "
        f"{fig['rounds']} timings in turn: JAX {_list(fig['top_timings'])}; NumPy "
        + "; ".join(f"{n}: {_list(v)}" for n, v in fig["numpy_batched_timings"].items())
    )
    if fig["jump_reading_sample_steps_per_s"] is not None:
        print(
            f"further row, {fig['jump_reading']}: JAX, {fig['jump_reading_samples']} samples: "
            f"{fig['jump_reading_sample_steps_per_s']:.4g} sample-steps/s"
        )
    print(
        f"compile {fig['headline_compile_s']:.1f} s (the headline's chunk program), "
        f"{fig['compile_s']:.1f} s (the earlier reading's); peak RSS {fig['peak_rss_mb']:.0f} MB"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main("--json" in sys.argv))
