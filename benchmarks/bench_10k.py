"""10,000 samples of the paper's case 2 over a 10 s trajectory: wall time and peak memory.

The scale the Monte-Carlo engine is sized for (issue target: under 4 minutes, under 4 GiB on
a 2-core CPU). Run: python benchmarks/bench_10k.py [--samples N] [--duration S]
"""

import argparse
import resource
import time

import cdpr_jax as cj

cj.use_host_devices()  # before JAX computes anything

import jax  # noqa: E402

from cdpr_jax.bench import _case2  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=10_000)
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    robot, traj, errors = _case2()
    settings = cj.ControllerSettings.build(duration=args.duration, locate_events=False)
    study = cj.Study(
        robot, traj, settings, cj.stiffness_model("uniform_pct", fraction=0.05), errors
    )
    t0 = time.perf_counter()
    res = cj.run_montecarlo(study, args.samples, jax.random.key(0))
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB -> GiB
    steps = args.samples * settings.timing.n_inner
    print(f"{args.samples} samples x {args.duration:g} s ({settings.timing.n_inner} inner periods)")
    print(f"  devices {len(jax.local_devices())}, block {res.timings['block_size']} per device")
    print(
        f"  wall {wall:.1f} s (compile {res.timings['compile_s']:.1f} s), "
        f"{steps / wall:.3g} sample-steps/s overall"
    )
    print(f"  peak resident memory {peak:.2f} GiB")
    print(
        f"  lost samples {int((res.per_sample['lost_steps'] > 0).sum())}, "
        f"flagged steps {res.flag_counts['flagged_steps']}"
    )
    print(f"  max position error: median {res.per_sample['max_position_error_m'].median():.3g} m")


if __name__ == "__main__":
    main()
