"""The controller: command schedule (high-level loop), inner-loop laws, actuator model,
trajectories.
"""

import cdpr_jax._jax  # noqa: F401  (float64 and the XLA flags before any JAX array)
