"""A per-step time budget: long verifications stop with `undecided` ("time budget")."""

from __future__ import annotations

import math
import time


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
