"""The main job's reading at scale: 10,000 samples x 60 s, wall time and peak memory.

The study of configs/study_case2_quick.yaml (the README's main job: case 2 on the 60 s
circle, K = 1000 N/m +-10 %, the l0 error U[-0.01, 0.1] cm drawn fresh at every measurement
between encoder and cable) over the whole circle, run with the main job's chunk, band, trace
and record arguments, one XLA host device per core as `cdpr-mc` sets them; the simulation
only (no certification). Target (issue 18): 10,000 x 60 s under 15 minutes on a 2-core CPU,
peak memory printed. Prints figures, asserts nothing.

    python benchmarks/bench_10k.py [--samples 10000] [--duration 60]
"""

import argparse
import os
import resource
import subprocess
import time

import cdpr_jax as cj

cj.use_host_devices()  # before jax is imported: jaxlib reads XLA_FLAGS when it loads

import jax  # noqa: E402

from cdpr_jax.bench import MAIN_JOB_RUN, main_job_study  # noqa: E402


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "uptime: unavailable"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=10_000)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--cache", default=None, help="a persistent JAX compilation cache folder")
    args = ap.parse_args()
    if args.cache:
        cj.use_compilation_cache(os.path.abspath(args.cache))
    study = main_job_study(duration=args.duration)
    steps = args.samples * study.settings.timing.n_inner
    print(
        f"the main job's reading: {args.samples} samples x {args.duration:g} s "
        f"({study.settings.timing.n_inner} inner periods, {steps:.3g} sample-steps)"
    )
    print(f"load before: {_uptime()}")
    t0, c0 = time.perf_counter(), time.process_time()
    res = cj.run_montecarlo(study, args.samples, jax.random.key(0), **MAIN_JOB_RUN)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB -> GiB
    t = res.timings
    print(f"  devices {len(jax.local_devices())}, block {t['block_size']} per device")
    print(
        f"  wall {wall:.1f} s = {wall / 60:.1f} min (setup {t.get('setup_s', float('nan')):.1f} s,"
        f" compile {t['compile_s']:.1f} s), CPU {cpu:.0f} s"
    )
    print(
        f"  {steps / wall:.3g} sample-steps/s overall, "
        f"{steps / max(wall - t['compile_s'], 1e-9):.3g} without the compilation"
    )
    print(f"  peak resident memory {peak:.2f} GiB")
    lost = int(res.per_sample["lost"].sum()) if "lost" in res.per_sample else -1
    print(f"  lost samples {lost}, flagged steps {res.flag_counts['flagged_steps']}")
    ps = res.per_sample
    print(
        f"  per-sample max position error: mean {ps['max_position_error_m'].mean() * 1e3:.3f} mm;"
        f" max tension deviation: mean {ps['max_tension_deviation_pct'].mean():.1f} %"
    )
    print(f"load after: {_uptime()}  ({os.cpu_count()} CPU cores)")


if __name__ == "__main__":
    main()
