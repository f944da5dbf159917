"""cdpr-jax: batched simulation of cable-driven parallel robots under discrete-time control.

float64 is switched on at import: the physics needs it.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from ._kinematics import Pose as Pose  # noqa: E402
from ._kinematics import attachment_points as attachment_points  # noqa: E402
from ._kinematics import gravity_wrench as gravity_wrench  # noqa: E402
from ._kinematics import inverse_kinematics as inverse_kinematics  # noqa: E402
from ._kinematics import make_pose as make_pose  # noqa: E402
from ._kinematics import rotation_from_vector as rotation_from_vector  # noqa: E402
from ._kinematics import rotation_to_vector as rotation_to_vector  # noqa: E402
from ._kinematics import unit_vectors as unit_vectors  # noqa: E402
from ._kinematics import wrench_matrix as wrench_matrix  # noqa: E402
from ._robot import Robot as Robot  # noqa: E402
from ._robot import RobotFileError as RobotFileError  # noqa: E402
from ._robot import load_robot as load_robot  # noqa: E402
from ._robot import robot_from_dict as robot_from_dict  # noqa: E402
from ._statics import Equilibrium as Equilibrium  # noqa: E402
from ._statics import potential_energy as potential_energy  # noqa: E402
from ._statics import residual as residual  # noqa: E402
from ._statics import solve_equilibrium as solve_equilibrium  # noqa: E402
from ._statics import static_terms as static_terms  # noqa: E402
from ._statics import stiffness_matrix as stiffness_matrix  # noqa: E402
from ._tension import TensionSolution as TensionSolution  # noqa: E402
from ._tension import optimal_tensions as optimal_tensions  # noqa: E402
from ._tension import rest_length_command as rest_length_command  # noqa: E402
from ._tension import solve_tension_qp as solve_tension_qp  # noqa: E402
