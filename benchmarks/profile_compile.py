"""Where the compile time of the main job's programs goes (prints figures; no asserts).

Builds the study of configs/study_case2_quick.yaml over a short window and compiles its two
engine programs (the start states, `_init_block`, and one time chunk, `_run_chunk`) for one
host device, as `run_montecarlo` makes them, without JAX's persistent cache. Printed per
program: the seconds of tracing and lowering and of XLA's compile, the fused kernels and
conditionals of the optimised program (XLA's CPU compile time grows with the number of
kernels it generates code for), and the share of its operations that come from each of the
engine's `jax.jit` building blocks (the damped FK of the rescue, the safeguarded extra
iterations, the rows kernels; "other" is the rest of the step), by the op_name metadata XLA
keeps.

    python benchmarks/profile_compile.py [--samples 256] [--duration 0.1]

A program compiled again from nothing is what a first run of a config pays (a second run in
a new process loads it from the persistent cache; docs/performance.md, "Compilation").
"""

from __future__ import annotations

import argparse
import collections
import re
import time

import cdpr_jax as cj  # before jax: it sets XLA_FLAGS

# isort: split
import jax  # noqa: E402

from cdpr_jax.bench import MAIN_JOB_RUN, main_job_study  # noqa: E402
from cdpr_jax.engine import montecarlo  # noqa: E402

# the engine's jitted building blocks, by the name XLA's op_name metadata gives them; an
# operation counts for the outermost of them on its path
PARTS = (
    "_damped_group",
    "_more_iterations",
    "_jacobi",
    "_terms",
    "cholesky_rows",
    "cholesky_rows_factor",
    "cholesky_solve_rows",
    "_rotate",
)


def _anatomy(hlo: str) -> tuple[int, int, collections.Counter]:
    """(fused kernels, conditionals, operations per part) of an optimised HLO text."""
    kernels = conditionals = 0
    parts: collections.Counter = collections.Counter()
    for line in hlo.splitlines():
        head = line.split(" metadata=")[0]
        if " = " not in head:
            continue
        kernels += " fusion(" in head
        conditionals += " conditional(" in head
        m = re.search(r'op_name="([^"]*)"', line)
        if m is None:
            continue
        path = m.group(1)
        found = [(path.find(f"jit({p})"), p) for p in PARTS if f"jit({p})" in path]
        parts[min(found)[1] if found else "other"] += 1
    return kernels, conditionals, parts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=256, help="samples (one block)")
    ap.add_argument("--duration", type=float, default=0.1, help="s of the 60 s circle")
    args = ap.parse_args()
    if args.samples < 1 or args.duration <= 0:
        ap.error("--samples and --duration must be positive")
    jax.config.update("jax_enable_compilation_cache", False)
    study = main_job_study(duration=args.duration)
    seen = {}

    def compiled_here(fn, args_per_device, devices):
        """`programs_for` for one device, timed in its two parts and kept for the report."""
        inner = getattr(fn, "__wrapped__", fn)  # jax.jit of a functools.partial
        name = getattr(getattr(inner, "func", inner), "__name__", "program")
        t0 = time.perf_counter()
        lowered = fn.lower(*args_per_device[0])
        t1 = time.perf_counter()
        program = lowered.compile()
        t2 = time.perf_counter()
        seen[name] = (t1 - t0, t2 - t1, program.as_text())
        return [program], t2 - t1

    montecarlo.programs_for = compiled_here
    device = jax.devices()[:1]
    cj.run_montecarlo(
        study, args.samples, jax.random.key(0), progress=False, devices=device, **MAIN_JOB_RUN
    )
    print(
        f"the main job's reading, {args.samples} samples x {args.duration:g} s, one host device"
        f" ({device[0]}), JAX {jax.__version__}, no persistent cache"
    )
    for name, (lower_s, compile_s, hlo) in seen.items():
        kernels, conditionals, parts = _anatomy(hlo)
        total = sum(parts.values())
        print(
            f"\n{name}: tracing and lowering {lower_s:.1f} s, XLA compile {compile_s:.1f} s; "
            f"{kernels:,} fused kernels, {conditionals} conditionals, {total:,} operations"
        )
        for part, n in parts.most_common():
            print(f"  {part:<20} {n:7,}  {100 * n / total:5.1f} %")


if __name__ == "__main__":
    main()
