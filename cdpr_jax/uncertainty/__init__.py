"""Uncertainty sources: stiffness, measurement error, start-pose error."""

import cdpr_jax._jax  # noqa: F401  (float64 and the XLA flags before any JAX array)
