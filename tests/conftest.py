"""Strict test settings shared by the whole suite: float64, no silent rank promotion."""

import os

os.environ.setdefault("XLA_FLAGS", "")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture
def key():
    return jax.random.key(0)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
