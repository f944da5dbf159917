"""Where the FK solves of the main job's reading need more than their first pass.

Runs the study of configs/study_case2_quick.yaml (as `benchmarks/bench_10k.py`) with host
callbacks wrapped around the engine's batch solves, and prints, for the jump's solve and the
period's own solve apart, how many sample-solves the first pass on rows did not settle
(not converged, or an iterate outside `branch_radius`), and how many safeguarded iterations
the groups of `step.EXTRA_GROUP` samples that missed ran. The callbacks slow the run several
times over: the figures are counts, not timings.

    python benchmarks/profile_solves.py [--samples 512] [--duration 3]
"""

import argparse
import collections

import cdpr_jax as cj

cj.use_host_devices()  # before jax is imported: jaxlib reads XLA_FLAGS when it loads

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from cdpr_jax.bench import MAIN_JOB_RUN, main_job_study  # noqa: E402
from cdpr_jax.engine import step  # noqa: E402

COUNTS = collections.Counter()


def _count(key, n):
    COUNTS[key] += int(n)


def _wrap(radius):
    """Wrap the solves `step` calls (looked up in its namespace when a program is traced)."""
    newton_rows, safeguarded_rows = step.newton_rows, step.safeguarded_rows

    def counted_newton_rows(robot, l0, k, pose, n_iter, tol, increment=None, **kw):
        out = newton_rows(robot, l0, k, pose, n_iter, tol, increment, **kw)
        if increment is None and "frozen" not in kw:
            return out  # the start equilibria (init_batch): every period's solve has a predictor
        sol = out[0] if kw.get("with_factor") else out
        kind = "jump" if kw.get("frozen") is not None else "period"
        finite = jnp.all(jnp.isfinite(pose.position), axis=-1)
        missed = jnp.sum(~(sol.converged & (sol.reach <= radius)) & finite)
        jax.debug.callback(_count, f"{kind}_solves", l0.shape[0])
        jax.debug.callback(_count, f"{kind}_missed", missed)
        return out

    def counted_safeguarded_rows(robot, l0, *args):
        jax.debug.callback(_count, "group_iterations", 1)
        return safeguarded_rows(robot, l0, *args)

    step.newton_rows = counted_newton_rows
    step.safeguarded_rows = counted_safeguarded_rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=512)
    ap.add_argument("--duration", type=float, default=3.0)
    args = ap.parse_args()
    study = main_job_study(duration=args.duration)
    _wrap(study.settings.solver.branch_radius)
    res = cj.run_montecarlo(study, args.samples, jax.random.key(0), **MAIN_JOB_RUN)
    jax.effects_barrier()
    n_inner = study.settings.timing.n_inner
    block = res.timings["block_size"]
    block_periods = n_inner * -(-args.samples // block)
    print(
        f"the main job's reading: {args.samples} samples x {args.duration:g} s "
        f"({n_inner} periods, blocks of {block} samples per device)"
    )
    for kind in ("jump", "period"):
        solves, missed = COUNTS[f"{kind}_solves"], COUNTS[f"{kind}_missed"]
        if solves:
            print(
                f"  the {kind}'s solve: {missed:,} of {solves:,} sample-solves not settled by"
                f" the first pass ({missed / solves:.3%})"
            )
    print(
        f"  safeguarded group iterations (groups of {step.EXTRA_GROUP}): "
        f"{COUNTS['group_iterations']:,}, {COUNTS['group_iterations'] / block_periods:.2f} "
        "per block-period"
    )
    print(f"  sample-periods rescued (damped FK): {res.flag_counts['rescued_steps']:,}")


if __name__ == "__main__":
    main()
