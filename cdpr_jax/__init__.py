"""cdpr-jax: batched simulation of cable-driven parallel robots under discrete-time control.

float64 is switched on at import: the physics needs it. YNNPACK fusions are turned off on
CPU unless XLA_FLAGS says otherwise (see `cdpr_jax._xla_flags`).
"""

from cdpr_jax._cache import use_compilation_cache as use_compilation_cache
from cdpr_jax._xla_flags import disable_ynn_fusions as _disable_ynn_fusions
from cdpr_jax._xla_flags import use_host_devices as use_host_devices

_disable_ynn_fusions()

import jax as _jax  # noqa: E402

_jax.config.update("jax_enable_x64", True)

from cdpr_jax.control.actuator import ActuatorParams as ActuatorParams  # noqa: E402
from cdpr_jax.control.actuator import actuator_rest_length as actuator_rest_length  # noqa: E402
from cdpr_jax.control.actuator import actuator_step as actuator_step  # noqa: E402
from cdpr_jax.control.actuator import actuator_velocity as actuator_velocity  # noqa: E402
from cdpr_jax.control.actuator import clip_order as clip_order  # noqa: E402
from cdpr_jax.control.laws import LAWS as LAWS  # noqa: E402
from cdpr_jax.control.laws import InnerLaw as InnerLaw  # noqa: E402
from cdpr_jax.control.laws import LawInputs as LawInputs  # noqa: E402
from cdpr_jax.control.laws import ModelInversion as ModelInversion  # noqa: E402
from cdpr_jax.control.laws import Proportional as Proportional  # noqa: E402
from cdpr_jax.control.laws import Velocity as Velocity  # noqa: E402
from cdpr_jax.control.laws import default_gains as default_gains  # noqa: E402
from cdpr_jax.control.laws import inner_law as inner_law  # noqa: E402
from cdpr_jax.control.laws import model_inversion_order as model_inversion_order  # noqa: E402
from cdpr_jax.control.laws import register_law as register_law  # noqa: E402
from cdpr_jax.control.schedule import CommandSchedule as CommandSchedule  # noqa: E402
from cdpr_jax.control.schedule import WorkspaceError as WorkspaceError  # noqa: E402
from cdpr_jax.control.schedule import command_schedule as command_schedule  # noqa: E402
from cdpr_jax.control.trajectory import Circle as Circle  # noqa: E402
from cdpr_jax.control.trajectory import Line as Line  # noqa: E402
from cdpr_jax.control.trajectory import ViaPoints as ViaPoints  # noqa: E402
from cdpr_jax.control.trajectory import make_trajectory as make_trajectory  # noqa: E402
from cdpr_jax.design.objective import FIGURES as FIGURES  # noqa: E402
from cdpr_jax.design.objective import Constraint as Constraint  # noqa: E402
from cdpr_jax.design.objective import Evaluator as Evaluator  # noqa: E402
from cdpr_jax.design.objective import Objective as Objective  # noqa: E402
from cdpr_jax.design.objective import draw_samples as draw_samples  # noqa: E402
from cdpr_jax.design.objective import risk as risk  # noqa: E402
from cdpr_jax.design.sensitivity import gradient_sensitivity as gradient_sensitivity  # noqa: E402
from cdpr_jax.design.sensitivity import sobol_indices as sobol_indices  # noqa: E402
from cdpr_jax.design.sensitivity import sobol_inputs as sobol_inputs  # noqa: E402
from cdpr_jax.design.tune import TuneResult as TuneResult  # noqa: E402
from cdpr_jax.design.tune import Variable as Variable  # noqa: E402
from cdpr_jax.design.tune import tune as tune  # noqa: E402
from cdpr_jax.design.tune import tuned_study as tuned_study  # noqa: E402
from cdpr_jax.engine.montecarlo import MonteCarloResult as MonteCarloResult  # noqa: E402
from cdpr_jax.engine.montecarlo import Study as Study  # noqa: E402
from cdpr_jax.engine.montecarlo import run_montecarlo as run_montecarlo  # noqa: E402
from cdpr_jax.engine.simulate import SimResult as SimResult  # noqa: E402
from cdpr_jax.engine.simulate import simulate as simulate  # noqa: E402
from cdpr_jax.engine.statistics import clopper_pearson as clopper_pearson  # noqa: E402
from cdpr_jax.engine.statistics import mean_ci as mean_ci  # noqa: E402
from cdpr_jax.engine.statistics import summarize as summarize  # noqa: E402
from cdpr_jax.engine.step import FlagThresholds as FlagThresholds  # noqa: E402
from cdpr_jax.engine.step import SampleParams as SampleParams  # noqa: E402
from cdpr_jax.engine.step import SimState as SimState  # noqa: E402
from cdpr_jax.physics.kinematics import Pose as Pose  # noqa: E402
from cdpr_jax.physics.kinematics import attachment_points as attachment_points  # noqa: E402
from cdpr_jax.physics.kinematics import gravity_wrench as gravity_wrench  # noqa: E402
from cdpr_jax.physics.kinematics import inverse_kinematics as inverse_kinematics  # noqa: E402
from cdpr_jax.physics.kinematics import make_pose as make_pose  # noqa: E402
from cdpr_jax.physics.kinematics import rotation_from_vector as rotation_from_vector  # noqa: E402
from cdpr_jax.physics.kinematics import rotation_to_vector as rotation_to_vector  # noqa: E402
from cdpr_jax.physics.kinematics import unit_vectors as unit_vectors  # noqa: E402
from cdpr_jax.physics.kinematics import wrench_matrix as wrench_matrix  # noqa: E402
from cdpr_jax.physics.robot import Robot as Robot  # noqa: E402
from cdpr_jax.physics.robot import RobotFileError as RobotFileError  # noqa: E402
from cdpr_jax.physics.robot import load_robot as load_robot  # noqa: E402
from cdpr_jax.physics.robot import robot_from_dict as robot_from_dict  # noqa: E402
from cdpr_jax.physics.statics import Equilibrium as Equilibrium  # noqa: E402
from cdpr_jax.physics.statics import potential_energy as potential_energy  # noqa: E402
from cdpr_jax.physics.statics import residual as residual  # noqa: E402
from cdpr_jax.physics.statics import solve_equilibrium as solve_equilibrium  # noqa: E402
from cdpr_jax.physics.statics import static_terms as static_terms  # noqa: E402
from cdpr_jax.physics.statics import stiffness_matrix as stiffness_matrix  # noqa: E402
from cdpr_jax.physics.tension import TensionSolution as TensionSolution  # noqa: E402
from cdpr_jax.physics.tension import optimal_tensions as optimal_tensions  # noqa: E402
from cdpr_jax.physics.tension import rest_length_command as rest_length_command  # noqa: E402
from cdpr_jax.physics.tension import solve_tension_qp as solve_tension_qp  # noqa: E402
from cdpr_jax.settings import ActuatorOptions as ActuatorOptions  # noqa: E402
from cdpr_jax.settings import ControlLaws as ControlLaws  # noqa: E402
from cdpr_jax.settings import ControllerSettings as ControllerSettings  # noqa: E402
from cdpr_jax.settings import SolverOptions as SolverOptions  # noqa: E402
from cdpr_jax.settings import Timing as Timing  # noqa: E402
from cdpr_jax.uncertainty.models import InitialPoseErrorModel as InitialPoseErrorModel  # noqa: E402
from cdpr_jax.uncertainty.models import MeasurementErrorModel as MeasurementErrorModel  # noqa: E402
from cdpr_jax.uncertainty.models import StiffnessModel as StiffnessModel  # noqa: E402
from cdpr_jax.uncertainty.models import initial_pose_offset as initial_pose_offset  # noqa: E402
from cdpr_jax.uncertainty.models import measurement_error as measurement_error  # noqa: E402
from cdpr_jax.uncertainty.models import sample_stiffness as sample_stiffness  # noqa: E402
