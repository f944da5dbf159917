"""The simulation engine: one control period, a single simulation, the Monte-Carlo driver
and its chunk program, metrics and reductions, host statistics.
"""

import cdpr_jax._jax  # noqa: F401  (float64 and the XLA flags before any JAX array)
