"""Time of one tuning step (the per-sample figures and their forward-mode Jacobian with
respect to the decision variables, then the objective and its gradient) against the forward
run alone, on the case-2 tuning config (configs/tune_case2.yaml: 1 s, the velocity gain and
tau_min), at 1024 samples by default.

    python benchmarks/bench_tune.py [--samples 1024] [--repeats 2] [--no-engine]
                                    [--devices 1,2]

Prints the compile time of each program (its first call) and the best of `repeats` calls;
the forward run is timed twice: the same evaluator without tangents, and the Monte-Carlo
engine (`run_montecarlo`) on the same samples (`--no-engine`: the evaluator only).
`--devices 1,2`: the evaluator's rows with the samples split over the first device, then
over the first two (the default: all local devices), one after the other in this process.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cdpr_jax

cdpr_jax.use_host_devices()

import jax  # noqa: E402
import numpy as np  # noqa: E402

from cdpr_jax.bench import positive_ints  # noqa: E402
from cdpr_jax.design.objective import temperatures_for  # noqa: E402
from cdpr_jax.design.tune import _penalised, study_values  # noqa: E402
from experiments import load_config  # noqa: E402
from experiments._config import build  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "tune_case2.yaml"


def _best(fn, repeats):
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return first, min(times), times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--no-engine", action="store_true", help="skip the run_montecarlo row")
    parser.add_argument(
        "--devices",
        type=positive_ints,
        default=[jax.local_device_count()],
        help="comma-separated device counts for the evaluator (default: all local devices)",
    )
    args = parser.parse_args()
    counts = args.devices
    if any(not 1 <= c <= jax.local_device_count() for c in counts):
        parser.error(f"--devices: counts between 1 and {jax.local_device_count()}, got {counts}")
    config = load_config(CONFIG, workspace=False)
    study = build(config).study()
    t = config.tune
    names = tuple(t.variables)
    x = np.array([study_values(study)[n] for n in names])
    o = t.objective
    objective = cdpr_jax.Objective(o.figure, o.risk, o.level, o.temperature)
    constraints = [
        cdpr_jax.Constraint(c.figure, c.limit, c.risk, c.level, c.weight, c.temperature)
        for c in t.constraints
    ]
    penalised = jax.jit(jax.grad(lambda f: _penalised(f, objective, constraints)[0]))
    params = cdpr_jax.draw_samples(study, args.samples, jax.random.key(0))
    temps = temperatures_for((objective, *(c.risk for c in constraints)))
    steps = args.samples * study.settings.timing.n_inner
    print(
        f"{args.samples} samples x {study.settings.timing.duration:g} s ({steps} sample-steps), "
        f"variables {names}, jax {jax.__version__}"
    )

    def evaluator_rows(ev):
        def tuning_step():
            exact, smooth, counts, jac = ev.figures_and_jacobian(x)
            g = penalised(jax.numpy.asarray(smooth))
            return np.einsum("sf,sfn->n", np.asarray(g), jac)

        def forward():
            ev.figures(x)

        on = f"{len(ev.devices)} device(s)"
        return [(f"tuning step, {on}", tuning_step), (f"forward, same evaluator, {on}", forward)]

    def engine():
        cdpr_jax.run_montecarlo(study, args.samples, jax.random.key(0), progress=False)

    rows = []
    for c in counts:
        ev = cdpr_jax.Evaluator(study, params, names, temps, devices=jax.local_devices()[:c])
        rows += evaluator_rows(ev)
    if not args.no_engine:
        rows.append(("forward, run_montecarlo", engine))
    for label, fn in rows:
        first, best, times = _best(fn, args.repeats)
        print(
            f"{label:38s} first call {first:8.1f} s   best {best:7.2f} s   "
            f"({steps / best:.3g} sample-steps/s; runs {[round(v, 2) for v in times]})",
            flush=True,
        )


if __name__ == "__main__":
    main()
