"""The NumPy reference engine (per-sample and batched), used by the bench and the tests."""

import cdpr_jax._jax  # noqa: F401  (float64 and the XLA flags before any JAX array)
