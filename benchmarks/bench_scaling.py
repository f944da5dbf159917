"""Scale-out benchmark: one sweep in this process and on local Dask clusters (prints figures;
no asserts).

    python benchmarks/bench_scaling.py [--points 8] [--samples 16] [--duration 0.05]
        [--workers 1,2] [--cache DIR]

For each worker count N: the start-up cost of a local cluster of N workers (the processes
started, JAX imported and its backend started in each by the worker plugin), the wall time
of an 8-point sweep on it (each point a small Monte-Carlo study: --samples samples over
--duration s; the points differ in the stiffness spread and the seed only, so a worker
compiles its programs once), and the time of one more point on the warm workers. The same
sweep in this process (no --cluster) is the reference. The figures depend on the load of the
machine: `uptime` is printed beside them. With --cache the workers share a persistent JAX
compilation cache (default: none, every process compiles).
"""

from __future__ import annotations

import argparse
import functools
import os
import subprocess
import tempfile
import time
from pathlib import Path

from cdpr_jax.bench import positive_ints

BASE = """\
robot: cogiro_paper
trajectory: {{kind: circle, centre: [0.0, 0.0, 2.0], radius: 1.0, period: 10.0,
  time_law: quintic}}
controller: {{dt1: 0.005, dt2: 0.001, duration: {duration}}}
uncertainty:
  stiffness: {{kind: uniform_pct, fraction: 0.05}}
  measurement_error: {{distribution: uniform, low: -0.01, high: 0.1, unit: mm}}
montecarlo: {{samples: {samples}, seed: 0, chunk_steps: {chunk}, band_stride: 5}}
outputs: {{figures: false}}
"""


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "uptime: unavailable"


def _same(serial: Path, other: Path) -> str:
    """Whether every point's per-sample table, bands and summary equal the serial sweep's."""
    import experiments

    names = sorted(p.name for p in serial.iterdir() if p.name.startswith("p"))
    differ = []
    for name in names:
        a, b = experiments.load(serial / name), experiments.load(other / name)
        if not all(a[t].equals(b[t]) for t in ("per_sample", "bands", "summary")):
            differ.append(name)
    if differ:
        return f"DIFFERENT from the serial sweep at {', '.join(differ)}"
    return f"all {len(names)} points bit-identical to the serial sweep"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--duration", type=float, default=0.05)
    ap.add_argument("--workers", type=positive_ints, default=[1, 2], help="workers per cluster")
    ap.add_argument("--cache", default=None, help="a persistent JAX compilation cache folder")
    ap.add_argument("--no-serial", action="store_true", help="skip the in-process reference")
    args = ap.parse_args()
    if args.cache:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = os.path.abspath(args.cache)
    os.environ.setdefault("XLA_FLAGS", "")

    import yaml

    from experiments import load_config, run_sweep
    from experiments._cluster import open_cluster
    from experiments._run import run_study

    steps = round(args.duration / 0.001)
    chunk = max(5, steps // 2 // 5 * 5)
    fractions = [0.01 * (i + 1) for i in range((args.points + 1) // 2)]
    tmp = Path(tempfile.mkdtemp(prefix="bench-scaling-"))
    text = BASE.format(duration=args.duration, samples=args.samples, chunk=chunk)
    text += f"sweep:\n  grid:\n    uncertainty.stiffness.fraction: {fractions}\n"
    text += "    montecarlo.seed: [0, 1]\n"
    path = tmp / "sweep.yaml"
    path.write_text(text)
    cfg = load_config(path, workspace=False)
    raw = yaml.safe_load(text)
    n_points = 2 * len(fractions)
    extra = tmp / "one.yaml"
    extra.write_text(text.replace("[0, 1]", "[7]").replace(str(fractions), "[0.5]"))
    extra_cfg, extra_raw = load_config(extra, workspace=False), yaml.safe_load(extra.read_text())
    run = functools.partial(run_study, progress=False)
    quiet = lambda s: None  # noqa: E731
    print(
        f"sweep of {n_points} points, each {args.samples} samples x {steps} inner periods "
        f"(small points: compilation is most of a point's first run); devices per process: "
        f"XLA_FLAGS={os.environ['XLA_FLAGS']!r}; cache: {args.cache or 'none'}"
    )
    print(f"load before: {_uptime()}")
    rows = []
    if not args.no_serial:
        t0 = time.perf_counter()
        run_sweep(cfg, raw, tmp / "serial", run, echo=quiet)
        wall = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_sweep(extra_cfg, extra_raw, tmp / "serial-extra", run, echo=quiet)
        rows.append(("in-process", None, wall, time.perf_counter() - t0))
        print(f"in-process: sweep {wall:.1f} s; load {_uptime()}")
    for n in args.workers:
        t0 = time.perf_counter()
        with open_cluster(f"local:{n}") as client:
            start = time.perf_counter() - t0

            def setup_s(dask_worker):
                return dask_worker.plugins["cdpr-jax-setup"].seconds

            warm = list(client.run(setup_s).values())
            t0 = time.perf_counter()
            run_sweep(cfg, raw, tmp / f"local{n}", run, echo=quiet, client=client)
            wall = time.perf_counter() - t0
            t0 = time.perf_counter()
            run_sweep(extra_cfg, extra_raw, tmp / f"local{n}-extra", run, echo=quiet, client=client)
            more = time.perf_counter() - t0
        rows.append((f"local:{n}", (start, max(warm)), wall, more))
        same = "" if args.no_serial else f"; {_same(tmp / 'serial', tmp / f'local{n}')}"
        print(f"local:{n}: start {start:.1f} s, sweep {wall:.1f} s{same}; load {_uptime()}")
    ref = next((r[2] for r in rows if r[0] == "local:1"), None)
    print()
    print(
        "| run | cluster start-up s | worker JAX setup s | sweep wall s | speed-up vs "
        "local:1 | one more point, warm s |"
    )
    print("|---|---|---|---|---|---|")
    for name, start, wall, more in rows:
        s = "-" if start is None else f"{start[0]:.1f}"
        w = "-" if start is None else f"{start[1]:.1f}"
        sp = f"{ref / wall:.2f}" if ref else "-"
        print(f"| {name} | {s} | {w} | {wall:.1f} | {sp} | {more:.1f} |")
    print(f"\nload after: {_uptime()}  ({os.cpu_count()} CPU cores)")
    print(f"results in {tmp}")


if __name__ == "__main__":
    main()
