"""How to add an uncertainty source: a new stiffness distribution is one class.

A newcomer's distribution: every cable is either stiffer or softer than its nominal by the
same fraction, each with probability 1/2 (a batch of cables from two suppliers). Subclassing
`cj.StiffnessModel` with a new `kind` registers it; `draw` gives one sample, `from_unit` the
same law from uniforms (for the Sobol analysis). Nothing else is edited: the Monte-Carlo engine
draws it, and `stiffness_model("two_point", ...)` (the form a study config uses) finds it.
"""

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cdpr_jax as cj
from tests.helpers import ROBOTS


@dataclasses.dataclass(frozen=True)
class TwoPointStiffness(cj.StiffnessModel):
    """K = K_nominal (1 - delta) or K_nominal (1 + delta), each with probability 1/2."""

    kind: ClassVar[str] = "two_point"
    delta: float = 0.05

    def __post_init__(self):
        if not 0.0 <= self.delta < 1.0:
            raise ValueError(f"delta: must be in [0, 1), got {self.delta}")

    @property
    def random(self):
        return self.delta > 0

    def draw(self, key, nominal):
        return self.from_unit(jax.random.uniform(key, nominal.shape, jnp.float64), nominal)

    def from_unit(self, u, nominal):
        return nominal * jnp.where(u < 0.5, 1.0 - self.delta, 1.0 + self.delta)


@pytest.mark.heavy
def test_a_new_stiffness_distribution_runs_through_the_engine():
    assert cj.STIFFNESS_KINDS["two_point"] is TwoPointStiffness
    model = cj.stiffness_model("two_point", delta=0.1)
    robot = cj.load_robot(ROBOTS / "cogiro_paper.yaml")
    trajectory = cj.Circle(centre=(0.0, 0.0, 2.0), radius=1.0, period=60.0, time_law="quintic")
    settings = cj.ControllerSettings.build(duration=0.01, locate_events=False)
    study = cj.Study(robot, trajectory, settings, model)
    res = cj.run_montecarlo(study, 8, jax.random.key(0), chunk_steps=10)
    ps = res.per_sample
    k = ps[[f"stiffness_{i + 1}_N_per_m" for i in range(8)]].to_numpy()
    k0 = np.asarray(robot.stiffness)
    # every drawn stiffness is one of the two values, and both occur
    softer, stiffer = np.isclose(k, 0.9 * k0, rtol=1e-15), np.isclose(k, 1.1 * k0, rtol=1e-15)
    assert (softer | stiffer).all() and softer.any() and stiffer.any()
    # the physics ran on them: no sample lost, the platform stays within a millimetre
    assert not ps["lost"].any()
    assert (ps["max_position_error_m"] < 1e-3).all()
    # and the stiffness matters: the samples' tension deviations differ
    assert ps["max_tension_deviation_N"].nunique() == len(ps)


def test_bad_parameters_name_the_field():
    with pytest.raises(ValueError, match="delta"):
        cj.stiffness_model("two_point", delta=1.5)
    with pytest.raises(ValueError, match="fraction: not a parameter of stiffness kind 'two_point'"):
        cj.stiffness_model("two_point", fraction=0.1)
