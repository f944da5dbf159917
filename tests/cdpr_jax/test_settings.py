"""The simulation's settings in four groups: options routed by name, checks per group."""

import dataclasses

import pytest

import cdpr_jax as cj
from cdpr_jax.settings import OPTIONS


def test_build_routes_every_option_to_its_group():
    s = cj.ControllerSettings.build(dt2=0.0005, law="velocity", time_constant=0.2, substeps=2)
    assert s.timing.dt2 == 0.0005 and s.laws.law == "velocity"
    assert s.actuator.time_constant == 0.2 and s.solver.substeps == 2
    # the others keep their defaults
    default = cj.ControllerSettings()
    assert s.timing.dt1 == default.timing.dt1 and s.solver.newton_tol == default.solver.newton_tol
    assert s.timing.ratio == 10 and s.timing.n_inner == s.timing.n_outer * 10


def test_options_and_build_are_inverse():
    s = cj.ControllerSettings.build(duration=0.3, tau_min=1.0, velocity_limit=0.5)
    assert cj.ControllerSettings.build(**s.options()) == s
    assert set(s.options()) == set(OPTIONS)
    # every option belongs to exactly one group, and each group's fields are all listed
    groups = {"timing": cj.Timing, "laws": cj.ControlLaws}
    groups |= {"actuator": cj.ActuatorOptions, "solver": cj.SolverOptions}
    for name, cls in groups.items():
        assert {f.name for f in dataclasses.fields(cls)} == {
            k for k, g in OPTIONS.items() if g == name
        }


def test_replace_keeps_the_rest_and_settings_stay_hashable():
    s = cj.ControllerSettings.build(duration=0.3, law="velocity")
    t = s.replace(duration=0.6)
    assert t.timing.duration == 0.6 and t.laws == s.laws and t.solver == s.solver
    assert hash(t) != hash(s) and hash(s.replace(duration=0.3)) == hash(s)


def test_unknown_option_and_wrong_group_are_refused():
    with pytest.raises(TypeError, match="unknown controller option.*'dt3'"):
        cj.ControllerSettings.build(dt3=0.1)
    with pytest.raises(TypeError, match="timing: need a Timing"):
        cj.ControllerSettings(timing=cj.SolverOptions())
    with pytest.raises(ValueError, match="jump_pieces: must be an integer >= 1"):
        cj.SolverOptions(jump_pieces=1.5)


def test_flag_thresholds_are_checked_and_are_the_schemas_flags():
    from experiments._schema import FlagsConfig

    with pytest.raises(ValueError, match="condition: must be positive"):
        cj.FlagThresholds(condition=0.0)
    with pytest.raises(ValueError, match="near_slack_gap: must be >= 0"):
        cj.FlagThresholds(near_slack_gap=-1e-9)
    # the config's flags section is made from the dataclass: same fields, same defaults
    default = cj.FlagThresholds()
    assert list(FlagsConfig.model_fields) == [f.name for f in dataclasses.fields(default)]
    assert cj.FlagThresholds(**FlagsConfig().model_dump()) == default
