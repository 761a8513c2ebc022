"""The clock a mission runs on: what time it is, and a way to let time pass.

On hardware time passes by itself and waiting is sleeping (`WallClock`). In simulation
nothing happens until the simulator is stepped, so there waiting *is* stepping the
world (fan_sim's `SimClock`; under PX4 SITL each step is a lockstep exchange). The
mission loop is written against this protocol alone, so the same code waits for a
take-off on both.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds in this clock's time base (monotonic; simulated time in simulation)."""
        ...

    def wait_until(self, t: float) -> None:
        """Let time pass until `t` (or as close before it as the clock's resolution allows:
        a simulator stops at the last physics step not after `t`)."""
        ...


class WallClock:
    """The machine's monotonic clock (or `now`, e.g. a camera reader's); waiting sleeps."""

    def __init__(self, now: Callable[[], float] = time.monotonic) -> None:
        self._now = now

    def now(self) -> float:
        return self._now()

    def wait_until(self, t: float) -> None:
        remaining = t - self._now()
        if remaining > 0:
            time.sleep(remaining)
