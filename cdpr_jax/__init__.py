"""cdpr-jax: batched simulation of cable-driven parallel robots under discrete-time control.

The public names load on first use (PEP 562): ``import cdpr_jax`` imports no JAX, so that
``cdpr_jax.settings`` and the other JAX-free parts serve tools that never simulate. The
first name that needs JAX imports it through `cdpr_jax._jax`, which switches float64 on
(the physics needs it) before any JAX array of cdpr_jax exists.

``import cdpr_jax`` does set one environment variable: it turns XLA's YNNPACK fusions off on
CPU (they slow the simulator down) unless XLA_FLAGS already names them. XLA reads the
variable when JAX first computes, so import cdpr_jax before any JAX computation; the other
way round, it warns (see `cdpr_jax._xla_flags`).
"""

from __future__ import annotations

import importlib

from cdpr_jax._xla_flags import disable_ynn_fusions

disable_ynn_fusions()

# public name -> the module that defines it (one name a line)
_EXPORTS = {
    "use_compilation_cache": "cdpr_jax._cache",
    "disable_ynn_fusions": "cdpr_jax._xla_flags",
    "use_host_devices": "cdpr_jax._xla_flags",
    "FKSolution": "cdpr_jax._types",
    "SimState": "cdpr_jax._types",
    "StepOutput": "cdpr_jax._types",
    "ActuatorParams": "cdpr_jax.control.actuator",
    "actuator_rest_length": "cdpr_jax.control.actuator",
    "actuator_step": "cdpr_jax.control.actuator",
    "actuator_velocity": "cdpr_jax.control.actuator",
    "clip_order": "cdpr_jax.control.actuator",
    "LAWS": "cdpr_jax.control.laws",
    "InnerLaw": "cdpr_jax.control.laws",
    "LawInputs": "cdpr_jax.control.laws",
    "ModelInversion": "cdpr_jax.control.laws",
    "Proportional": "cdpr_jax.control.laws",
    "Velocity": "cdpr_jax.control.laws",
    "default_gains": "cdpr_jax.control.laws",
    "inner_law": "cdpr_jax.control.laws",
    "model_inversion_order": "cdpr_jax.control.laws",
    "register_law": "cdpr_jax.control.laws",
    "CommandSchedule": "cdpr_jax.control.schedule",
    "WorkspaceError": "cdpr_jax.control.schedule",
    "command_schedule": "cdpr_jax.control.schedule",
    "Circle": "cdpr_jax.control.trajectory",
    "Line": "cdpr_jax.control.trajectory",
    "ViaPoints": "cdpr_jax.control.trajectory",
    "make_trajectory": "cdpr_jax.control.trajectory",
    "FIGURES": "cdpr_jax.design.objective",
    "Constraint": "cdpr_jax.design.objective",
    "Evaluator": "cdpr_jax.design.objective",
    "Objective": "cdpr_jax.design.objective",
    "draw_samples": "cdpr_jax.design.objective",
    "risk": "cdpr_jax.design.objective",
    "gradient_sensitivity": "cdpr_jax.design.sensitivity",
    "sobol_indices": "cdpr_jax.design.sensitivity",
    "sobol_inputs": "cdpr_jax.design.sensitivity",
    "TuneResult": "cdpr_jax.design.tune",
    "Variable": "cdpr_jax.design.tune",
    "tune": "cdpr_jax.design.tune",
    "tuned_study": "cdpr_jax.design.tune",
    "MonteCarloResult": "cdpr_jax.engine.montecarlo",
    "Study": "cdpr_jax.engine.montecarlo",
    "run_montecarlo": "cdpr_jax.engine.montecarlo",
    "SimResult": "cdpr_jax.engine.simulate",
    "simulate": "cdpr_jax.engine.simulate",
    "clopper_pearson": "cdpr_jax.engine.statistics",
    "mean_ci": "cdpr_jax.engine.statistics",
    "summarize": "cdpr_jax.engine.statistics",
    "FlagThresholds": "cdpr_jax.settings",
    "SampleParams": "cdpr_jax._types",
    "Pose": "cdpr_jax.physics.kinematics",
    "attachment_points": "cdpr_jax.physics.kinematics",
    "gravity_wrench": "cdpr_jax.physics.kinematics",
    "inverse_kinematics": "cdpr_jax.physics.kinematics",
    "make_pose": "cdpr_jax.physics.kinematics",
    "rotation_from_vector": "cdpr_jax.physics.kinematics",
    "rotation_to_vector": "cdpr_jax.physics.kinematics",
    "unit_vectors": "cdpr_jax.physics.kinematics",
    "wrench_matrix": "cdpr_jax.physics.kinematics",
    "Robot": "cdpr_jax.physics.robot",
    "RobotFileError": "cdpr_jax.physics.robot",
    "load_robot": "cdpr_jax.physics.robot",
    "robot_from_dict": "cdpr_jax.physics.robot",
    "Equilibrium": "cdpr_jax.physics.statics",
    "potential_energy": "cdpr_jax.physics.statics",
    "residual": "cdpr_jax.physics.statics",
    "solve_equilibrium": "cdpr_jax.physics.statics",
    "static_terms": "cdpr_jax.physics.statics",
    "stiffness_matrix": "cdpr_jax.physics.statics",
    "TensionSolution": "cdpr_jax.physics.tension",
    "optimal_tensions": "cdpr_jax.physics.tension",
    "rest_length_command": "cdpr_jax.physics.tension",
    "solve_tension_qp": "cdpr_jax.physics.tension",
    "ActuatorOptions": "cdpr_jax.settings",
    "ControlLaws": "cdpr_jax.settings",
    "ControllerSettings": "cdpr_jax.settings",
    "SolverOptions": "cdpr_jax.settings",
    "Timing": "cdpr_jax.settings",
    "InitialPoseErrorModel": "cdpr_jax.uncertainty.models",
    "MeasurementErrorModel": "cdpr_jax.uncertainty.models",
    "initial_pose_offset": "cdpr_jax.uncertainty.models",
    "measurement_error": "cdpr_jax.uncertainty.models",
    "STIFFNESS_KINDS": "cdpr_jax.uncertainty.stiffness",
    "FixedStiffness": "cdpr_jax.uncertainty.stiffness",
    "LogNormalStiffness": "cdpr_jax.uncertainty.stiffness",
    "NominalStiffness": "cdpr_jax.uncertainty.stiffness",
    "NormalStiffness": "cdpr_jax.uncertainty.stiffness",
    "StiffnessModel": "cdpr_jax.uncertainty.stiffness",
    "UniformStiffness": "cdpr_jax.uncertainty.stiffness",
    "sample_stiffness": "cdpr_jax.uncertainty.stiffness",
    "stiffness_model": "cdpr_jax.uncertainty.stiffness",
}
# the subpackages and modules reachable as attributes (``cdpr_jax.engine.montecarlo``)
_SUBMODULES = (
    "baseline",
    "bench",
    "control",
    "design",
    "engine",
    "physics",
    "settings",
    "uncertainty",
)

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is not None:
        value = getattr(importlib.import_module(module), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value  # the next access finds it without this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS, *_SUBMODULES})
