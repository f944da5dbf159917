"""The main job's reading at several block sizes, compiled once each and timed in turn in one
process.

On a shared 2-core machine the speed drifts by 20-30 % from one minute to the next, so two
versions timed in separate processes one after the other can differ by that much for no
reason of their own (docs/performance.md). Here every variant is compiled first, then the
variants are timed round after round, one after the other, in the same process: a drift
slows every variant of a round alike. Printed: each round's rates, then per variant the
best and the median (sample-steps per second, wall clock of `run_montecarlo` with the main
job's run arguments, its programs already compiled).

`--ablate-extra` adds, for every block size, a variant in which the extra Newton iterations
of the samples that the first pass did not settle are skipped and those samples taken as
they are: its results are wrong, and its rate only bounds what that stage costs.

    python benchmarks/bench_blocks.py [--samples 8192] [--duration 0.5]
        [--block-sizes 128,256,512] [--rounds 4] [--ablate-extra]
"""

import argparse
import statistics
import time

import cdpr_jax as cj

cj.use_host_devices()  # before jax is imported: jaxlib reads XLA_FLAGS when it loads

import jax  # noqa: E402

from cdpr_jax.bench import MAIN_JOB_RUN, main_job_study, positive_ints  # noqa: E402
from cdpr_jax.engine import montecarlo, step  # noqa: E402

_ABLATED = [False]  # read when a program is traced


def _ablatable():
    """Let the programs traced while _ABLATED[0] is True skip the extra iterations (the
    engine's program cache is keyed on that too, so both kinds of program coexist)."""
    more = step._more_iterations

    def maybe_more(robot, l0, k, solved, accepted, previous, settings):
        if _ABLATED[0]:
            return solved, accepted | True
        return more(robot, l0, k, solved, accepted, previous, settings=settings)

    step._more_iterations = maybe_more
    make = montecarlo._program.__wrapped__  # the engine's own, without its cache
    programs = {}

    def program(kind, **static):
        key = (_ABLATED[0], kind, tuple(sorted(static.items(), key=lambda kv: kv[0])))
        if key not in programs:
            programs[key] = make(kind, **static)
        return programs[key]

    montecarlo._program = program


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=8192)
    ap.add_argument("--duration", type=float, default=0.5, help="s of the 60 s circle")
    ap.add_argument(
        "--block-sizes", type=positive_ints, default=[128, 256, 512], help="samples per device"
    )
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--ablate-extra", action="store_true")
    args = ap.parse_args()
    sizes = args.block_sizes
    if args.rounds < 1 or args.samples < 1:
        ap.error("--rounds and --samples must be positive")
    variants = [(f"block {b}", b, False) for b in sizes]
    if args.ablate_extra:
        _ablatable()
        variants += [(f"block {b}, extra iterations skipped", b, True) for b in sizes]
    study = main_job_study(duration=args.duration)
    steps = args.samples * study.settings.timing.n_inner

    def run(block, ablated):
        _ABLATED[0] = ablated
        t0 = time.perf_counter()
        cj.run_montecarlo(
            study, args.samples, jax.random.key(1), progress=False, block_size=block,
            **MAIN_JOB_RUN,
        )  # fmt: skip
        return steps / (time.perf_counter() - t0)

    print(
        f"the main job's reading, {args.samples} samples x {args.duration:g} s, "
        f"{len(jax.devices())} host device(s); sample-steps/s"
    )
    for name, block, ablated in variants:
        t0 = time.perf_counter()
        run(block, ablated)
        print(f"  compiled {name}: {time.perf_counter() - t0:.1f} s", flush=True)
    rates = {name: [] for name, _, _ in variants}
    for r in range(args.rounds):
        for name, block, ablated in variants:
            rates[name].append(run(block, ablated))
        print(f"  round {r + 1}: " + ", ".join(f"{k} {v[-1]:.3g}" for k, v in rates.items()))
    for name, v in rates.items():
        print(f"  {name}: best {max(v):.3g}, median {statistics.median(v):.3g}")


if __name__ == "__main__":
    main()
