"""Physics of the robot: geometry and kinematics, cable statics, the batched Newton
forward kinematics, tension distribution.
"""

import cdpr_jax._jax  # noqa: F401  (float64 and the XLA flags before any JAX array)
