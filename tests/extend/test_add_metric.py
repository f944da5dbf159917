"""Adding a metric: one class, given to the engine in the list of metrics for one run.

The new metric here is the time each cable's tension spends above a threshold. It is written
once (init, update on a batch of step outputs, finalize on the host) and appended to the
default list; `run_montecarlo` then carries it to per_sample (one column per cable) and
`simulate` to its metrics, with nothing else to edit.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cdpr_jax as cj
from cdpr_jax.engine.metrics import METRICS, Column, Metric
from tests.cdpr_jax.test_montecarlo import CIRCLE, ERRORS, ROBOT

SETTINGS = cj.ControllerSettings.build(duration=0.02, locate_events=False)
STUDY = cj.Study(ROBOT, CIRCLE, SETTINGS, cj.stiffness_model("uniform_pct", fraction=0.05), ERRORS)


@dataclasses.dataclass(frozen=True)
class TimeAboveTension(Metric):
    """Time (s) each cable's tension is above `threshold_N` (the tension at the end of a
    period held over the period)."""

    threshold_N: float = 0.4

    name = "time_above_tension"
    columns = (
        Column(
            "time_above_tension_s",
            "s",
            "time above the tension threshold (s)",
            cables="time_above_tension_{i}_s",
        ),
    )

    def init(self, n_samples, m):
        return {
            "periods": jnp.zeros(n_samples, jnp.int64),
            "above": jnp.zeros((n_samples, m), jnp.int64),
        }

    def update(self, acc, out):
        return {
            "periods": acc["periods"] + 1,
            "above": acc["above"] + (out.tensions > self.threshold_N),
        }

    def finalize(self, acc, duration):
        return {"time_above_tension_s": duration * acc["above"] / acc["periods"][:, None]}


@pytest.mark.heavy
def test_a_new_metric_reaches_per_sample():
    metric = TimeAboveTension(threshold_N=0.4)
    key = jax.random.key(5)
    res = cj.run_montecarlo(
        STUDY, 4, key, chunk_steps=10, metrics=(*METRICS, metric), progress=False
    )
    m, duration = ROBOT.n_cables, SETTINGS.timing.duration
    columns = [f"time_above_tension_{i}_s" for i in range(1, m + 1)]
    got = res.per_sample[columns].to_numpy()
    for i in range(4):
        # sample i run alone, its time series the independent reference
        one = cj.simulate(
            ROBOT,
            CIRCLE,
            SETTINGS,
            stiffness=res.per_sample.filter(like="stiffness_").to_numpy()[i],
            error_model=ERRORS,
            key=jax.random.fold_in(jax.random.fold_in(key, i), 1),
            metrics=(*METRICS, metric),
        )
        tensions = one.timeseries[[f"tension_{c}_N" for c in range(1, m + 1)]].to_numpy()
        want = duration * np.mean(tensions > metric.threshold_N, axis=0)
        np.testing.assert_allclose(got[i], want, rtol=1e-12, atol=0)
        np.testing.assert_allclose(one.metrics["time_above_tension_s"], want, rtol=1e-12, atol=0)
    # the threshold splits: some cable-samples spend part of the run above it, some none
    assert (got == 0).any() and ((got > 0) & (got < duration)).any()
