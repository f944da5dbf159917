"""`cdpr-mc bench`: throughput of the full two-loop step on the paper's case 2.

Prints, in one run: JAX sample-steps per second for 1, 1024 and 8192 samples, the compile
time, the peak resident memory, and the same step in NumPy written two ways (a per-sample loop
and batched over samples with np.linalg.solve on stacked systems), with the ratios. The NumPy
step is the engine's full step (`cdpr_jax._numpy_step.run_full`: measurement errors,
predictor, Newton, flags, metrics, bands, records); the core step alone (actuator and
Newton, `inner_step`) is printed beside it. The two figures of the headline ratio (JAX at
the largest sample count, the batched NumPy full step) are taken in turn, twice each, and
each side keeps its best; every timing is printed.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import resource
import sys
import time

import numpy as np

__all__ = ["main", "measure"]


def _case2():
    from pathlib import Path

    import cdpr_jax as cj

    root = Path(__file__).resolve().parents[1]
    robot = cj.load_robot(root / "configs" / "robots" / "cogiro_paper.yaml")
    traj = cj.Circle(centre=(0.0, 0.0, 2.0), radius=1.0, period=10.0, time_law="quintic")
    errors = cj.MeasurementErrorModel(
        distribution="uniform", low=-0.01, high=0.1, unit="mm", mode="fresh"
    )
    return robot, traj, errors


def numpy_start(robot, traj, n_samples, seed=0):
    """The start of the NumPy baseline: the robot at rest at the start of the case-2 circle
    (equilibrium of the initial rest lengths), per-sample stiffness +-5 %, and the command of
    the first high-level period. Returns (state, l0c, k) as NumPy arrays."""
    import cdpr_jax as cj

    settings = cj.ControllerSettings(duration=0.01)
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


def numpy_full_start(robot, traj, n_samples, settings, seed=0, schedule=None):
    """The start of the full NumPy step (`cdpr_jax._numpy_step.run_full`) on the circle: the
    actuators at rest on the initial rest lengths, every sample's platform in the equilibrium
    of its own stiffness (+-5 %, by 10 NumPy Newton iterations from the desired first pose,
    the equilibrium of the nominal stiffness), as the JAX engine starts. `schedule`: the
    `command_schedule` of `settings`, if already computed. Returns (robot_np, schedule as
    NumPy arrays, cfg, state, k)."""
    import jax

    import cdpr_jax as cj

    from ._numpy_step import FullSettings, FullState, _newton, robot_arrays
    from ._simulate import default_gains
    from ._step import FlagThresholds

    if schedule is None:
        schedule = cj.command_schedule(robot, traj, settings)
    schedule = jax.tree_util.tree_map(np.asarray, schedule)
    robot_np = robot_arrays(robot)
    rng = np.random.default_rng(seed)
    m = robot.n_cables
    k = np.asarray(robot.stiffness) * (1 + rng.uniform(-0.05, 0.05, (n_samples, m)))
    l0 = np.tile(schedule.initial_l0, (n_samples, 1))
    p = np.tile(schedule.desired_position[0], (n_samples, 1))
    rot = np.tile(schedule.desired_rotation[0], (n_samples, 1, 1))
    p, rot, rho, taut, _, _, conv, _ = _newton(robot_np, l0, k, p, rot, 10, settings.newton_tol)
    if not conv.all():
        raise RuntimeError("NumPy baseline: no equilibrium for some sample's stiffness")
    th = FlagThresholds()
    cfg = FullSettings(
        settings.ratio,
        settings.dt2,
        settings.time_constant,
        default_gains(settings)[0],
        settings.velocity_limit,
        settings.newton_iterations,
        settings.newton_extra_iterations,
        settings.newton_tol,
        settings.branch_radius,
        th.near_slack_tension,
        th.near_slack_gap,
        th.condition,
    )
    zeros = np.zeros_like(l0)
    state = FullState(p, rot, l0, zeros, l0, taut, np.zeros((n_samples, 6)), zeros, rho)
    return robot_np, schedule, cfg, state, k


def _numpy_full_rate(
    robot, traj, errors, settings, schedule, n_samples, n_steps, batched, repeats=2
):
    """Best of `repeats` timings of the full NumPy step (`run_full`: the JAX engine's step and
    reductions, the case-2 error model drawn with NumPy's generator), sample-steps per s;
    `batched` False: one sample at a time (the per-sample loop). `settings` (and its
    `schedule`): at least `n_steps` inner periods long."""
    from ._numpy_step import FullState, run_full

    robot_np, schedule, cfg, state0, k = numpy_full_start(
        robot, traj, n_samples, settings, schedule=schedule
    )
    lo, hi = errors.low * errors.scale, errors.high * errors.scale
    m = k.shape[1]
    band = min(10, n_steps)
    best = 0.0
    for rep in range(repeats):
        rng = np.random.default_rng(rep)
        t0 = time.perf_counter()
        if batched:
            run_full(
                robot_np,
                schedule,
                cfg,
                state0,
                k,
                n_steps,
                lambda j: rng.uniform(lo, hi, (n_samples, m)),
                band_stride=band,
            )
        else:
            for s in range(n_samples):
                run_full(
                    robot_np,
                    schedule,
                    cfg,
                    FullState(*(x[s : s + 1] for x in state0)),
                    k[s : s + 1],
                    n_steps,
                    lambda j: rng.uniform(lo, hi, (1, m)),
                    band_stride=band,
                )
        best = max(best, n_samples * n_steps / (time.perf_counter() - t0))
    return best


def _numpy_rate(robot, traj, n_samples, n_steps, batched, n_newton, repeats=2):
    """Best of `repeats` timings of the core NumPy step (`inner_step`: the same Newton
    iteration count as the JAX kernel, the P law with Kp = 100 1/s, U = 0.1 s, dt2 = 1 ms,
    no measurement error, no metrics or flags), sample-steps per s."""
    from ._numpy_step import inner_step, robot_arrays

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


def _timed(cj, study, n, chunk_steps) -> float:
    import jax

    t0 = time.perf_counter()
    cj.run_montecarlo(study, n, jax.random.key(1), chunk_steps=chunk_steps, progress=False)
    return n * study.settings.n_inner / (time.perf_counter() - t0)


def measure(
    sample_counts=(1, 1024, 8192),
    duration=2.0,
    chunk_steps=250,
    numpy_counts=(1024, 8192),
    jump_samples=1024,
    numpy_sample_steps=20480,
    rounds=2,
) -> dict:
    """Run the benchmark and return its figures (see the module docstring).

    JAX runs `duration` s of the trajectory for each of `sample_counts` (wall clock of a
    run after the compiling one, setup included); the reading with jumps runs
    `jump_samples`; batched NumPy runs each of `numpy_counts` (the full step and the core
    step) with the JAX kernel's Newton iteration count, about `numpy_sample_steps`
    sample-steps per timing. The two figures of the headline ratio (JAX at the largest
    count, the batched NumPy full step) are the best of `rounds` timings each, taken in turn
    (`top_timings`, `numpy_batched_timings` list them all); the other figures are the best
    of 2 (NumPy) or one timing (JAX)."""
    import jax

    import cdpr_jax as cj

    if rounds < 1:
        raise ValueError(f"rounds: must be >= 1, got {rounds}")
    robot, traj, errors = _case2()
    settings = cj.ControllerSettings(duration=duration, locate_events=False)
    study = cj.Study(robot, traj, settings, cj.StiffnessModel("uniform_pct", fraction=0.05), errors)
    rates, compile_s = {}, None
    top = max(sample_counts)
    for n in sample_counts:
        # a first run compiles (its first chunk is the compile figure); a later one, with
        # other samples, is timed on the wall clock, setup included (command schedule,
        # sampling, initial states); the largest count's timings come below
        first = cj.run_montecarlo(
            study, n, jax.random.key(0), chunk_steps=chunk_steps, progress=False
        )
        if compile_s is None:
            compile_s = first.timings["compile_s"]
        if n != top:
            rates[str(n)] = _timed(cj, study, n, chunk_steps)
    # the reading of docs/reproduction.md that moves the real cable at every measurement
    # (fresh error at the encoder, cm): every period starts with a jump of the equilibrium
    jump_study = dataclasses.replace(
        study, error_model=dataclasses.replace(errors, unit="cm", location="encoder")
    )
    cj.run_montecarlo(
        jump_study, jump_samples, jax.random.key(0), chunk_steps=chunk_steps, progress=False
    )
    jump_rate = _timed(cj, jump_study, jump_samples, chunk_steps)
    n_newton = settings.newton_iterations
    # the full step (the same work as the JAX engine's) and the core (actuator and Newton only)
    full_steps = {n: max(20, numpy_sample_steps // n) for n in numpy_counts}
    np_settings = dataclasses.replace(
        settings, duration=max(50, *full_steps.values()) * settings.dt2
    )
    np_schedule = cj.command_schedule(robot, traj, np_settings)
    common = (robot, traj, errors, np_settings, np_schedule)
    # The figures the headline ratio divides are taken in turn, `rounds` times: the JAX
    # engine at the largest sample count, then batched NumPy at each count; each side keeps
    # its best. This machine's speed drifts over minutes, and a ratio of two figures taken
    # minutes apart would carry that drift.
    top_timings, numpy_timings = [], {str(n): [] for n in numpy_counts}
    for _ in range(rounds):
        top_timings.append(_timed(cj, study, top, chunk_steps))
        for n, steps in full_steps.items():
            numpy_timings[str(n)].append(
                _numpy_full_rate(*common, n, steps, batched=True, repeats=1)
            )
    rates[str(top)] = max(top_timings)
    rates = {str(n): rates[str(n)] for n in sample_counts}
    batched_by_n = {n: max(v) for n, v in numpy_timings.items()}
    batched = max(batched_by_n.values())  # the strongest NumPy figure
    loop = _numpy_full_rate(*common, 4, 50, batched=False)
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
        "platform": platform.processor() or platform.machine(),
        "jax_version": jax.__version__,
        "numpy_version": np.__version__,
        "case": "paper case 2 step (CoGiRo paper variant, K = 1000 N/m +-5 %, l0 error "
        "U[-0.01, 0.1] mm fresh in the feedback path, P law, the first "
        f"{duration:g} s of the 10 s circle)",
        "steps_per_sample": settings.n_inner,
        "sample_steps_per_s": rates,
        "jump_reading_samples": jump_samples,
        "jump_reading_sample_steps_per_s": jump_rate,
        "numpy_loop_sample_steps_per_s": loop,
        "numpy_batched_sample_steps_per_s": batched,
        "numpy_batched_by_samples": batched_by_n,
        "rounds": rounds,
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


def main(json_output: bool = False) -> int:
    """Print the figures (`--json`: one JSON object). Run it before anything else computes with
    JAX in the process, so that the CPU is split into one XLA host device per core."""
    from ._xla_flags import use_host_devices

    use_host_devices()
    fig = measure()
    if json_output:
        print(json.dumps(fig, indent=2))
        return 0
    print(f"cdpr-jax benchmark: {fig['case']}")
    print(f"  device {fig['device']}, jax {fig['jax_version']}, numpy {fig['numpy_version']}")
    for n, r in fig["sample_steps_per_s"].items():
        print(f"  JAX, {n:>5} samples: {r:12.4g} sample-steps/s")
    print(
        f"  JAX, {fig['jump_reading_samples']} samples, l0 error at the encoder (jumps), cm: "
        f"{fig['jump_reading_sample_steps_per_s']:.4g} sample-steps/s"
    )
    print(f"  NumPy per-sample loop: {fig['numpy_loop_sample_steps_per_s']:12.4g} sample-steps/s")
    for n, r in fig["numpy_batched_by_samples"].items():
        print(f"  NumPy batched, {n:>5} samples: {r:12.4g} sample-steps/s")
    print(
        f"  NumPy core step only (actuator + Newton): loop "
        f"{fig['numpy_core_loop_sample_steps_per_s']:.4g}, batched "
        + ", ".join(f"{n}: {r:.4g}" for n, r in fig["numpy_core_batched_by_samples"].items())
    )
    print(
        f"  ratios at the largest batch: x{fig['ratio_vs_numpy_loop']:.0f} vs loop, "
        f"x{fig['ratio_vs_numpy_batched']:.1f} vs the best batched NumPy "
        f"(x{fig['ratio_vs_numpy_core_batched']:.1f} vs its core step); best of "
        f"{fig['rounds']} timings in turn: JAX "
        + ", ".join(f"{r:.4g}" for r in fig["top_timings"])
        + "; NumPy "
        + "; ".join(
            f"{n}: " + ", ".join(f"{r:.4g}" for r in v)
            for n, v in fig["numpy_batched_timings"].items()
        )
    )
    print(f"  compile {fig['compile_s']:.1f} s, peak RSS {fig['peak_rss_mb']:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main("--json" in sys.argv))
