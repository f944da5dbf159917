"""Non-finite inputs are never certified; the time budget; the record's optional jump fields."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import certify
from certify._float_fk import cogiro_jump_record, cogiro_record


@pytest.fixture(scope="module")
def rec():
    return cogiro_record(np.random.default_rng(21))[0]


def _both(record):
    """(arb certificate, fast-pass status name, fast-pass reason, fast decided)."""
    arb = certify.verify_step(record, kantorovich=False)
    fr = certify.fast_pass(certify.RecordBatch.from_records([record]))
    return arb, certify.STATUS_NAMES[fr.status[0]], fr.reason[0], bool(fr.decided[0])


def test_nan_end_position_refuted_by_both(rec):
    """Regression: a NaN position_end used to be certified (gap NaN compared False)."""
    bad = dataclasses.replace(rec, position_end=np.array([np.nan, 0.0, 2.0]))
    arb, fast, reason, decided = _both(bad)
    assert arb.status == certify.REFUTED and "position_end" in arb.reason
    assert arb.gap == np.inf and arb.position_gap == np.inf
    assert decided and fast == "refuted" and "not finite (position_end)" in reason


def test_one_nan_rotation_entry_refuted_by_both(rec):
    """Regression: one NaN entry of rotation_end was dropped by max() and certified."""
    r = rec.rotation_end.copy()
    r[0, 1] = np.nan
    bad = dataclasses.replace(rec, rotation_end=r)
    arb, fast, reason, decided = _both(bad)
    assert arb.status == certify.REFUTED and "rotation_end" in arb.reason
    assert arb.rotation_gap == np.inf and arb.gap == np.inf
    assert decided and fast == "refuted" and "rotation_end" in reason


@pytest.mark.parametrize(
    "field", ["l0_start", "stiffness", "position_start", "order", "velocity_start", "exit_points"]
)
def test_nan_model_input_undecided_by_both(rec, field):
    value = np.array(getattr(rec, field), dtype=float)
    value.flat[1] = np.nan
    arb, fast, reason, decided = _both(dataclasses.replace(rec, **{field: value}))
    assert arb.status == certify.UNDECIDED and field in arb.reason
    assert decided and fast == "undecided" and field in reason


def test_inf_and_nonpositive_time_constant_undecided(rec):
    u = rec.time_constant.copy()
    u[2] = 0.0
    arb, fast, reason, _ = _both(dataclasses.replace(rec, time_constant=u))
    assert arb.status == certify.UNDECIDED and "time_constant" in arb.reason
    assert fast == "undecided" and "time_constant" in reason
    k = rec.stiffness.copy()
    k[0] = np.inf
    arb, fast, reason, _ = _both(dataclasses.replace(rec, stiffness=k))
    assert arb.status == certify.UNDECIDED and fast == "undecided" and "stiffness" in reason


def test_time_budget_gives_undecided(rec):
    c = certify.verify_step(rec, time_budget=0.0)
    assert c.status == certify.UNDECIDED and c.reason.startswith("time budget")
    assert certify.verify_step(rec, time_budget=None).status == certify.CERTIFIED


def test_time_budget_stops_an_event_search():
    """A step with an event needs several times the work of a plain step: a budget of a
    few ms stops it with 'time budget' (never a verdict)."""
    ev, _ = cogiro_record(np.random.default_rng(5), event="taut->slack", slack_cable=1)
    c = certify.verify_step(ev, kantorovich=False, time_budget=0.005)
    assert c.status == certify.UNDECIDED and c.reason.startswith("time budget")


def test_jump_fields_all_or_none(rec):
    with pytest.raises(ValueError, match="jump fields come together"):
        dataclasses.replace(rec, l0_before=rec.l0_start)


def test_records_without_jump_fields_round_trip(rec):
    d = rec.to_dict()
    assert "l0_before" not in d  # the old form
    back = certify.StepRecord.from_dict(json.loads(json.dumps(d)))
    assert not back.has_jump and back.l0_before is None
    d_null = {**d, "l0_before": None, "position_before": None}  # nulls read as absent
    assert not certify.StepRecord.from_dict(d_null).has_jump


def test_jump_record_round_trip():
    jrec = cogiro_jump_record(np.random.default_rng(0))[0]
    back = certify.StepRecord.from_dict(json.loads(json.dumps(jrec.to_dict())))
    assert back.has_jump
    for name in ("l0_before", "position_before", "rotation_before", "taut_before"):
        np.testing.assert_array_equal(getattr(back, name), getattr(jrec, name), err_msg=name)
