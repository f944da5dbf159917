"""Time of one tuning step (the per-sample figures and their forward-mode Jacobian with
respect to the decision variables, then the objective and its gradient) against the forward
run alone, on the case-2 tuning config (configs/tune_case2.yaml: 1 s, the velocity gain and
tau_min), at 1024 samples by default.

    python benchmarks/bench_tune.py [--samples 1024] [--repeats 2] [--no-engine]

Prints the compile time of each program (its first call) and the best of `repeats` calls;
the forward run is timed twice: the same evaluator without tangents, and the Monte-Carlo
engine (`run_montecarlo`) on the same samples (`--no-engine`: the evaluator only).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cdpr_jax

cdpr_jax.use_host_devices()

import jax  # noqa: E402
import numpy as np  # noqa: E402

from experiments import load_config  # noqa: E402
from experiments._config import build  # noqa: E402
from experiments._tune import _study  # noqa: E402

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
    args = parser.parse_args()
    config = load_config(CONFIG, workspace=False)
    study = _study(cdpr_jax, build(config))
    t = config.tune
    names = tuple(t.variables)
    x = np.array([cdpr_jax.design.tune.study_values(study)[n] for n in names])
    o = t.objective
    objective = cdpr_jax.Objective(o.figure, o.risk, o.level, o.temperature)
    constraints = [
        cdpr_jax.Constraint(c.figure, c.limit, c.risk, c.level, c.weight, c.temperature)
        for c in t.constraints
    ]
    _penalised = cdpr_jax.design.tune._penalised
    penalised = jax.jit(jax.grad(lambda f: _penalised(f, objective, constraints)[0]))
    params = cdpr_jax.draw_samples(study, args.samples, jax.random.key(0))
    temps = cdpr_jax.design.objective.temperatures_for((objective, *(c.risk for c in constraints)))
    ev = cdpr_jax.Evaluator(study, params, names, temps)
    steps = args.samples * study.settings.timing.n_inner
    print(
        f"{args.samples} samples x {study.settings.timing.duration:g} s ({steps} sample-steps), "
        f"variables {names}, devices {[str(d) for d in ev.devices]}, jax {jax.__version__}"
    )

    def tuning_step():
        exact, smooth, counts, jac = ev.figures_and_jacobian(x)
        g = penalised(jax.numpy.asarray(smooth))
        return np.einsum("sf,sfn->n", np.asarray(g), jac)

    def forward():
        ev.figures(x)

    def engine():
        cdpr_jax.run_montecarlo(study, args.samples, jax.random.key(0), progress=False)

    rows = [("tuning step (values + Jacobian)", tuning_step), ("forward, same evaluator", forward)]
    if not args.no_engine:
        rows.append(("forward, run_montecarlo", engine))
    for label, fn in rows:
        first, best, times = _best(fn, args.repeats)
        print(
            f"{label:34s} first call {first:8.1f} s   best {best:7.2f} s   "
            f"({steps / best:.3g} sample-steps/s; runs {[round(v, 2) for v in times]})",
            flush=True,
        )


if __name__ == "__main__":
    main()
