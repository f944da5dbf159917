"""A per-step time budget: long verifications stop with `undecided` ("time budget")."""

from __future__ import annotations

import math
import os
import time


def _default_budget() -> float | None:
    """The default time budget per step: 5 s, or $CERTIFY_TIME_BUDGET (seconds; "none" for
    no budget), read once when `certify` is imported (a slow or shared machine, or a test
    run that must not depend on the machine's speed, sets it)."""
    raw = os.environ.get("CERTIFY_TIME_BUDGET")
    if raw is None or not raw.strip():
        return 5.0
    if raw.strip().lower() in ("none", "off", "inf"):
        return None
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"CERTIFY_TIME_BUDGET: seconds or 'none', got {raw!r}") from None
    if not value > 0:
        raise ValueError(f"CERTIFY_TIME_BUDGET: must be > 0 s, got {raw!r}")
    return value


# s per step on the ball-arithmetic path, past which a step is `undecided` ("time budget")
DEFAULT_TIME_BUDGET = _default_budget()


class BudgetExceeded(Exception):
    """The time budget of the step is spent (args[0]: the budget in s)."""


class Deadline:
    """Checkpoint clock: `check()` raises `BudgetExceeded` once `seconds` have passed.

    The verification calls `check()` between its units of work (one Krawczyk test, one slice
    of the event search, one Newton step of an event), so a step stops within one unit of
    work past its budget. seconds=None or inf: no budget.
    """

    def __init__(self, seconds: float | None):
        self.seconds = math.inf if seconds is None else float(seconds)
        self.end = time.perf_counter() + self.seconds

    def check(self) -> None:
        if time.perf_counter() > self.end:
            raise BudgetExceeded(self.seconds)


NO_DEADLINE = Deadline(None)
