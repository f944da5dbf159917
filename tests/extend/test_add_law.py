"""Adding an inner-loop law: one small class, registered by name, run by the engine.

The new law is a saturated P law, order = clip(Kp (l0c - l0m), -v_sat, v_sat): its two
gains are the dataclass's fields (per-sample traced values in the engine), `default` gives
them for a `ControllerSettings`, `order` computes the velocity order from the `LawInputs`.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import cdpr_jax as cj
from tests.helpers import ROBOTS


@cj.register_law("saturated_proportional")
@dataclasses.dataclass(frozen=True)
class SaturatedProportional(cj.InnerLaw):
    gain: float  # Kp, 1/s
    saturation: float  # m/s, the largest order

    @classmethod
    def default(cls, settings):
        # a slow winch (3e-5 m/s): the saturation acts in the first hundredths of a second
        return cls(gain=1.0 / (settings.laws.look_ahead * settings.timing.dt1), saturation=3e-5)

    def order(self, inputs):
        order = self.gain * (inputs.l0c - inputs.l0m)
        return jnp.clip(order, -self.saturation, self.saturation)


@pytest.mark.heavy
def test_a_new_law_runs_in_the_simulator():
    robot = cj.load_robot(ROBOTS / "cogiro_paper.yaml")
    circle = cj.Circle(centre=(0.0, 0.0, 2.0), radius=1.0, period=10.0, time_law="quintic")
    settings = cj.ControllerSettings.build(duration=0.02, law="saturated_proportional")
    res = cj.simulate(robot, circle, settings)

    outs, schedule = res.outputs, res.schedule
    law = SaturatedProportional.default(settings)
    dt2, ratio = settings.timing.dt2, settings.timing.ratio
    u = np.full((1, robot.n_cables), settings.actuator.time_constant)  # every period, cable
    # the engine sent the law's order: Kp (l0c - l0m) with l0m measured at k dt1, saturated
    l0m = outs.start.l0[::ratio].repeat(ratio, axis=0)  # no measurement error: l0m = l0
    l0c = np.asarray(schedule.l0c).repeat(ratio, axis=0)
    expected = np.clip(law.gain * (l0c - l0m), -law.saturation, law.saturation)
    np.testing.assert_allclose(outs.order, expected, rtol=1e-12, atol=1e-15)
    assert np.any(np.abs(outs.order) == law.saturation)  # the saturation acts in this run
    # the actuators followed it: the closed form of the first-order model over each period
    l0_end = cj.actuator_rest_length(outs.start.l0, outs.start.velocity, outs.order, u, dt2)
    np.testing.assert_allclose(outs.l0, l0_end, rtol=0, atol=1e-13)
    np.testing.assert_allclose(
        outs.start.velocity[1:],
        cj.actuator_velocity(outs.start.velocity[:-1], outs.order[:-1], u, dt2),
        rtol=0,
        atol=1e-13,
    )
    # and the platform stayed in equilibrium on its trajectory
    assert np.all(outs.converged)
    assert np.all(outs.residual <= settings.solver.newton_tol)
    assert np.max(outs.position_error) < 1e-2
