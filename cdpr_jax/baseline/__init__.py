"""The NumPy reference engine (per-sample and batched), used by the bench and the tests."""
