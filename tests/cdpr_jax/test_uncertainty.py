"""Uncertainty sampling: moments with sigma-based bounds, positivity, bias vs fresh, units."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from cdpr_jax.uncertainty.models import (
    MeasurementErrorModel,
    measured_rest_length,
    measurement_error,
    real_rest_length,
)
from cdpr_jax.uncertainty.stiffness import sample_stiffness, stiffness_model

N = 20_000  # samples; bounds below are 5 standard errors (false failure ~ 1e-6 per check)
M = 4
NOMINAL = jnp.array([1000.0, 500.0, 2000.0, 1000.0])


def _draw(model, key, nominal=NOMINAL):
    keys = jax.random.split(key, N)
    return np.asarray(jax.vmap(lambda k: sample_stiffness(model, k, nominal))(keys))


def _check_mean_std(x, mean, std, name):
    """Sample mean and std, per column, within 5 standard errors of the expected values.

    Standard error of the mean ``std / sqrt(n)``; of the sample std
    ``std sqrt((kurtosis - 1) / 4n)`` (delta method), with the sample's own kurtosis.
    """
    n = x.shape[0]
    got_mean, got_std = x.mean(axis=0), x.std(axis=0, ddof=1)
    kurtosis = stats.kurtosis(x, axis=0, fisher=False)
    se_mean = std / np.sqrt(n)
    se_std = std * np.sqrt((kurtosis - 1.0) / (4.0 * n))
    assert np.all(np.abs(got_mean - mean) <= 5 * se_mean), f"{name}: mean {got_mean} vs {mean}"
    assert np.all(np.abs(got_std - std) <= 5 * se_std), f"{name}: std {got_std} vs {std}"


def test_nominal_and_fixed(key):
    nominal = sample_stiffness(stiffness_model(), key, NOMINAL)
    np.testing.assert_array_equal(nominal, NOMINAL)
    paper = (1050, 900, 950, 1020, 1010, 1000, 1040, 980)
    k = sample_stiffness(stiffness_model("fixed", values=paper), key, jnp.full(8, 1000.0))
    assert k.dtype == jnp.float64
    np.testing.assert_array_equal(k, paper)
    with pytest.raises(ValueError, match="values"):
        sample_stiffness(stiffness_model("fixed", values=paper), key, NOMINAL)


def test_uniform_pct_moments_and_bounds(key):
    p = 0.1
    k = _draw(stiffness_model("uniform_pct", fraction=p), key)
    rel = k / np.asarray(NOMINAL)[None, :] - 1.0
    assert np.all(np.abs(rel) <= p)
    _check_mean_std(rel, 0.0, p / np.sqrt(3.0), "uniform_pct")


def test_normal_moments(key):
    f = 0.05  # truncation at K = 0 is 20 sigma away: moments of the plain normal
    k = _draw(stiffness_model("normal", fraction=f), key)
    _check_mean_std(k, np.asarray(NOMINAL), f * np.asarray(NOMINAL), "normal")


def test_normal_is_positive_and_truncated_at_zero(key):
    f = 0.8  # a plain normal would give ~11 % non-positive draws
    k = _draw(stiffness_model("normal", fraction=f), key)
    assert np.all(k > 0.0)
    lower = -1.0 / f
    mean = stats.truncnorm.mean(lower, np.inf)
    std = stats.truncnorm.std(lower, np.inf)
    z = (k / np.asarray(NOMINAL)[None, :] - 1.0) / f
    _check_mean_std(z, mean, std, "truncated normal")


def test_lognormal_median_and_log_moments(key):
    s = 0.2
    k = _draw(stiffness_model("lognormal", sigma_log=s), key)
    assert np.all(k > 0.0)
    log_rel = np.log(k / np.asarray(NOMINAL)[None, :])
    _check_mean_std(log_rel, 0.0, s, "lognormal")
    # Median: the fraction below nominal is 1/2 within 5 binomial standard errors.
    below = (log_rel < 0).mean(axis=0)
    assert np.all(np.abs(below - 0.5) <= 5 * 0.5 / np.sqrt(N))


def test_stiffness_is_reproducible_and_key_dependent(key):
    model = stiffness_model("uniform_pct", fraction=0.05)
    a = sample_stiffness(model, key, NOMINAL)
    np.testing.assert_array_equal(a, sample_stiffness(model, key, NOMINAL))
    assert not np.allclose(a, sample_stiffness(model, jax.random.key(1), NOMINAL))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"kind": "gamma"}, "kind"),
        ({"kind": "fixed"}, "values"),
        ({"kind": "fixed", "values": (1000.0, -5.0)}, "values"),
        ({"kind": "fixed", "values": ()}, "values"),
        ({"kind": "normal", "values": (1000.0,)}, "values"),
        ({"kind": "uniform_pct", "fraction": 1.0}, "fraction"),
        ({"kind": "normal", "fraction": -0.1}, "fraction"),
        ({"kind": "normal", "fraction": float("nan")}, "fraction"),
        ({"kind": "lognormal", "sigma_log": -0.1}, "sigma_log"),
    ],
)
def test_stiffness_model_validation(kwargs, name):
    with pytest.raises(ValueError, match=name):
        stiffness_model(**kwargs)


def test_measurement_uniform_moments_and_unit(key):
    model = MeasurementErrorModel("uniform", low=-0.01, high=0.1, unit="cm")
    keys = jax.random.split(key, N)
    e = np.asarray(jax.vmap(lambda k: measurement_error(model, k, 0, M))(keys))
    assert e.dtype == np.float64
    lo, hi = -0.01e-2, 0.1e-2  # metres
    assert np.all((e >= lo) & (e <= hi))
    _check_mean_std(e, (lo + hi) / 2, (hi - lo) / np.sqrt(12.0), "uniform error")


def test_measurement_normal_moments_in_mm(key):
    model = MeasurementErrorModel("normal", mean=0.5, std=2.0, unit="mm", mode="bias")
    keys = jax.random.split(key, N)
    e = np.asarray(jax.vmap(lambda k: measurement_error(model, k, 7, M))(keys))
    _check_mean_std(e, 0.5e-3, 2.0e-3, "normal error")


def test_unit_conversion(key):
    errors = {
        unit: measurement_error(MeasurementErrorModel("uniform", -1.0, 2.0, unit=unit), key, 3, M)
        for unit in ("m", "cm", "mm")
    }
    np.testing.assert_allclose(errors["cm"], errors["m"] * 1e-2, rtol=1e-15)
    np.testing.assert_allclose(errors["mm"], errors["m"] * 1e-3, rtol=1e-15)


def test_bias_is_constant_over_measurements(key):
    model = MeasurementErrorModel("uniform", low=-1.0, high=1.0, unit="mm", mode="bias")
    first = measurement_error(model, key, 0, M)
    for j in (1, 2, 17, 10_000):
        np.testing.assert_array_equal(measurement_error(model, key, j, M), first)


def test_fresh_differs_between_measurements_and_is_fold_in_reproducible(key):
    model = MeasurementErrorModel("normal", mean=0.0, std=1.0, unit="mm", mode="fresh")
    steps = jnp.arange(6)
    together = jax.vmap(lambda j: measurement_error(model, key, j, M))(steps)
    # Distinct between measurements ...
    assert len({tuple(np.asarray(row)) for row in together}) == 6
    # ... and each one the same whether drawn in one chunk, one at a time, or by fold_in.
    for j in range(6):
        alone = measurement_error(model, key, j, M)
        np.testing.assert_array_equal(together[j], alone)
        by_hand = 1e-3 * jax.random.normal(jax.random.fold_in(key, j), (M,), jnp.float64)
        np.testing.assert_array_equal(alone, by_hand)
    later_chunk = jax.vmap(lambda j: measurement_error(model, key, j, M))(steps[3:])
    np.testing.assert_array_equal(later_chunk, together[3:])


def test_no_error_is_zero(key):
    e = measurement_error(MeasurementErrorModel(), key, 5, M)
    np.testing.assert_array_equal(e, np.zeros(M))


def test_location_sign_conventions():
    l0 = jnp.array([9.0, 9.5])
    e = jnp.array([1e-3, -2e-3])
    fb = MeasurementErrorModel("uniform", -1, 1, unit="mm", location="feedback")
    enc = dataclasses.replace(fb, location="encoder")
    for model in (fb, enc):  # in both conventions the reading exceeds the truth by e
        diff = measured_rest_length(model, l0, e) - real_rest_length(model, l0, e)
        np.testing.assert_allclose(diff, e, rtol=1e-12, atol=1e-16, err_msg=model.location)
    np.testing.assert_array_equal(real_rest_length(fb, l0, e), l0)
    np.testing.assert_array_equal(measured_rest_length(enc, l0, e), l0)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"distribution": "laplace"}, "distribution"),
        ({"unit": "inch"}, "unit"),
        ({"mode": "sometimes"}, "mode"),
        ({"location": "motor"}, "location"),
        ({"distribution": "uniform", "low": 0.1, "high": -0.01}, "low"),
        ({"distribution": "normal", "std": -1.0}, "std"),
        ({"distribution": "normal", "mean": float("inf")}, "mean"),
    ],
)
def test_measurement_model_validation(kwargs, name):
    with pytest.raises(ValueError, match=name):
        MeasurementErrorModel(**kwargs)


def test_the_config_schema_knows_the_shipped_stiffness_kinds():
    from typing import get_args

    from cdpr_jax.uncertainty.stiffness import STIFFNESS_KINDS
    from experiments._schema import StiffnessConfig

    shipped = {k for k, cls in STIFFNESS_KINDS.items() if cls.__module__.startswith("cdpr_jax.")}
    assert set(get_args(StiffnessConfig.model_fields["kind"].annotation)) == shipped
