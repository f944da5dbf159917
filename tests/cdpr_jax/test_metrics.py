"""The metric list: checks of a list, the per_sample layout, the headline columns."""

import numpy as np
import pytest

from cdpr_jax.engine.metrics import (
    METRICS,
    ConfigurationChanges,
    Loss,
    check_metrics,
    finalize_all,
    headline_columns,
    per_sample_columns,
)


def test_a_list_with_a_repeated_name_or_a_stranger_is_refused():
    with pytest.raises(ValueError, match="metrics: metric names must be unique.*loss"):
        check_metrics((*METRICS, Loss()))
    with pytest.raises(TypeError, match="metrics: need Metric objects"):
        check_metrics((*METRICS, "max_position_error_m"))
    assert check_metrics(None) == METRICS


def test_a_finalize_that_misses_a_column_is_refused():
    class Partial(ConfigurationChanges):
        name = "partial"

        def finalize(self, acc, duration):
            return {"configuration_changes": acc.sum(-1)}

    metric = Partial()
    with pytest.raises(ValueError, match="metrics: partial.finalize gave"):
        finalize_all((metric,), {"partial": np.zeros((2, 3), np.int64)}, 1.0)


def test_per_sample_spreads_cables_and_names_codes():
    loss, changes = Loss(), ConfigurationChanges()
    acc = {
        "loss": {
            "steps": np.array([4, 4]),
            "lost": np.array([0, 2]),
            "reason": np.array([0, 2]),
            "distance": np.array([np.nan, 0.5]),
        },
        "configuration_changes": np.array([[1, 0, 2], [0, 0, 1]]),
    }
    values = finalize_all((loss, changes), acc, 0.4)
    cols = per_sample_columns((loss, changes), values)
    assert list(cols["loss_reason"]) == ["", "fold"]
    np.testing.assert_allclose(cols["lost_at_s"], [np.nan, 0.4 * 3 / 4], rtol=1e-15)
    np.testing.assert_array_equal(cols["configuration_changes"], [3, 1])
    np.testing.assert_array_equal(cols["configuration_changes_3"], [2, 1])
    assert "configuration_changes_per_cable" not in cols


def test_the_headline_columns_are_the_reports():
    names = [c.name for c in headline_columns()]
    assert names == [
        "max_position_error_m",
        "mean_position_error_m",
        "max_tension_deviation_N",
        "mean_tension_deviation_N",
        "max_tension_deviation_pct",
        "mean_tension_deviation_pct",
        "configuration_changes",
    ]
