"""Simulated time with events in it: what the realism models need of the clock.

A command that perception sends is applied a latency later, a frame in transit is
rendered at its capture time, an estimator samples the vehicle at its rate: each is an
event at a time of its own, between the frames. `Timeline.advance(t)` steps the world to
`t` and, on the way, stops at each event's time to fire it, in time order. The world is
then where `World.step_until(event time)` leaves it (the last physics step not after
it), as for a camera frame. Under PX4 the world's stepper is the lockstep bridge, so
the events fall between PX4's steps too.
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from fan_sim.frame_source import _check_reached
from fan_sim.world import World

# Times closer than this are the same time (float sums of frame periods and latencies).
TIME_EPS = 1e-9


@dataclass(order=True)
class Event:
    time: float
    order: int
    action: Callable[[], None] = field(compare=False)
    cancelled: bool = field(default=False, compare=False)

    def cancel(self) -> None:
        self.cancelled = True


class Timeline:
    """The world's simulated time, stepped through the events scheduled in it."""

    def __init__(self, world: World) -> None:
        self.world = world
        self._events: list[Event] = []
        self._order = itertools.count()

    @property
    def now(self) -> float:
        return self.world.time

    def schedule(self, t: float, action: Callable[[], None]) -> Event:
        """Fire `action` when time reaches `t` (at the next advance when `t` is past)."""
        event = Event(float(t), next(self._order), action)
        heapq.heappush(self._events, event)
        return event

    def advance(self, t: float) -> None:
        """Step the world to `t`, firing every event due by then at its own time."""
        events, world = self._events, self.world
        while events and events[0].time <= t + TIME_EPS:
            event = heapq.heappop(events)
            if event.cancelled:
                continue
            world.step_until(event.time)
            event.action()
        world.step_until(t)

    @property
    def pending(self) -> int:
        return sum(not e.cancelled for e in self._events)


class TimelineClock:
    """The mission's clock (fan_core.clock.Clock) when realism models are on: waiting
    advances the timeline, so the events between the frames fire during take-off and
    landing too."""

    def __init__(self, timeline: Timeline) -> None:
        self.timeline = timeline

    def now(self) -> float:
        return self.timeline.now

    def wait_until(self, t: float) -> None:
        self.timeline.advance(t)
        _check_reached(self.timeline.world, t, "waiting")


class CostMeter:
    """Wall time spent in each realism model, for the benchmark and the summary."""

    def __init__(self, clock: Callable[[], float] = time.perf_counter) -> None:
        self._clock = clock
        self.seconds: dict[str, float] = {}

    @contextmanager
    def measure(self, name: str) -> Iterator[None]:
        start = self._clock()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + self._clock() - start

    @property
    def total_s(self) -> float:
        return sum(self.seconds.values())
