"""Perception latency in simulated time.

On the drone a frame taken at t is processed while time goes on; its command reaches the
autopilot at t + latency, and the camera's frames of the meantime wait in the
latest-frame reader's buffer of one (fan_core.io.video.LatestFrameReader), where each new
one replaces the last. In the simulator perception takes no simulated time at all, so
these models put the time back:

- `PerceptionLatency` says how long each frame takes: a fixed value, a lognormal draw
  around it (seeded), the paper's figure for a pipeline (fan_sim.realism.profiles), or
  this machine's measured compute time scaled by a factor (not deterministic);
- `PerceptionTimer` holds when perception started on the current frame and when it is
  free again (the frame source hands out the next frame then, see source.py);
- `DelayedCommands` is the Vehicle the follower talks to: it holds a velocity command
  sent before perception's result would exist until then (the follower, told by the
  frame source's `result_ready`, sends its commands at that time already).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from fan_core.types import VehicleState, VelocityCommand
from fan_core.vehicle.base import Vehicle
from fan_sim.realism.config import LatencySection
from fan_sim.realism.profiles import AUTO_BACKEND, BACKENDS, TRACKERS
from fan_sim.realism.timeline import TIME_EPS, Event, Timeline


class PerceptionLatency:
    """How long perception takes per frame. `mean_s` None: measured (wall time x factor).
    `tracking_s`: staged, a frame the tracker alone handled takes this, one the detector
    ran on `mean_s` (known once the frame is processed: `for_frame`)."""

    def __init__(self, mean_s: float | None, jitter_s: float = 0.0,
                 rng: np.random.Generator | None = None, factor: float = 1.0,
                 tracking_s: float | None = None) -> None:
        self.mean_s = mean_s
        self.jitter_s = jitter_s
        self.factor = factor
        self.tracking_s = tracking_s
        self._rng = rng or np.random.default_rng(0)
        self._mu, self._sigma = _lognormal(mean_s, jitter_s)
        self._tracking_mu, self._tracking_sigma = _lognormal(tracking_s, jitter_s)

    @classmethod
    def from_config(cls, cfg: LatencySection, detector: str, width: int, height: int,
                    rng: np.random.Generator) -> PerceptionLatency:
        value = cfg.perception
        if value == "measured":
            return cls(None, factor=cfg.measured_factor)
        if isinstance(value, str):
            name = AUTO_BACKEND[detector] if value == "auto" else value
            value = BACKENDS[name].latency_s(width, height)
        tracking = cfg.tracking
        if isinstance(tracking, str):
            tracking = TRACKERS[tracking].latency_s(width, height)
        return cls(float(value), cfg.jitter_s, rng,
                   tracking_s=None if tracking is None else float(tracking))

    @property
    def measured(self) -> bool:
        return self.mean_s is None

    @property
    def staged(self) -> bool:
        return self.tracking_s is not None and self.mean_s is not None

    @property
    def known_in_advance(self) -> bool:
        """Each frame's latency can be drawn before it is processed (`draw`)."""
        return not (self.measured or self.staged)

    @property
    def zero(self) -> bool:
        return self.mean_s == 0.0

    def draw(self) -> float:
        """The next frame's latency (not for `measured` or staged)."""
        if not self.known_in_advance or self.mean_s is None:
            raise ValueError("PerceptionLatency.draw: a measured or staged latency is "
                             "known only after the frame was processed; use measure() or "
                             "for_frame()")
        return self._draw(self.mean_s, self._mu, self._sigma)

    def for_frame(self, detector_ran: bool) -> float:
        """Staged: the latency of a frame the detector ran on, or that only the tracker
        handled."""
        if self.mean_s is None or self.tracking_s is None:
            raise ValueError("PerceptionLatency.for_frame: only for a staged latency "
                             "(latency.tracking set)")
        if detector_ran:
            return self._draw(self.mean_s, self._mu, self._sigma)
        return self._draw(self.tracking_s, self._tracking_mu, self._tracking_sigma)

    def _draw(self, mean: float, mu: float, sigma: float) -> float:
        if sigma == 0.0:
            return mean
        return float(self._rng.lognormal(mu, sigma))

    def measure(self, wall_s: float) -> float:
        return self.factor * max(wall_s, 0.0)


def _lognormal(mean: float | None, std: float) -> tuple[float, float]:
    """(mu, sigma) of the lognormal with this mean and standard deviation: always
    positive, skewed towards the slow frames as compute times are; sigma 0: no jitter."""
    if mean is None or mean <= 0.0 or std <= 0.0:
        return 0.0, 0.0
    sigma = math.sqrt(math.log1p((std / mean) ** 2))
    return math.log(mean) - 0.5 * sigma ** 2, sigma


class PerceptionTimer:
    """Perception's current frame: when it started (simulated time) and how long it
    takes. A measured latency is taken when first asked for (the follower's command),
    from the wall time since `start`."""

    def __init__(self, latency: PerceptionLatency,
                 wall: Callable[[], float] = time.perf_counter) -> None:
        self.latency = latency
        # Staged: did the detector run on the frame perception last processed (set by
        # whoever holds the pipeline: the rig's observer).
        self.detector_ran: Callable[[], bool] = lambda: True
        self._wall = wall
        self.started: float | None = None
        self._wall_start = 0.0
        self._latency: float | None = None
        self.total_s = 0.0  # sum of the latencies of the frames so far
        self.frames = 0
        self.detector_frames = 0  # staged: of those, the ones the detector ran on

    def start(self, t: float, latency_s: float | None) -> None:
        """Perception takes a frame at simulated time `t`; `latency_s` None: measure."""
        self._finish()
        self.started = t
        self._latency = latency_s
        self._wall_start = self._wall()

    def latency_s(self) -> float:
        if self._latency is None:
            if self.latency.staged:
                ran = self.detector_ran()
                self.detector_frames += ran
                self._latency = self.latency.for_frame(ran)
            else:
                self._latency = self.latency.measure(self._wall() - self._wall_start)
        return self._latency

    def busy_until(self) -> float:
        """When perception is free for the next frame (its result for this one exists)."""
        if self.started is None:
            return -math.inf
        return self.started + self.latency_s()

    def _finish(self) -> None:
        if self.started is not None:
            self.total_s += self.latency_s()
            self.frames += 1


class DelayedCommands(Vehicle):
    """The follower's vehicle with perception latency: a velocity command reaches the
    vehicle when perception's result for the frame would exist (`PerceptionTimer`).
    Take-off, hold and land are not perception's: they pass at once, and drop a command
    still on its way (it must not override a landing)."""

    def __init__(self, inner: Vehicle, timeline: Timeline, timer: PerceptionTimer) -> None:
        self.inner = inner
        self.timeline = timeline
        self.timer = timer
        self._pending: list[Event] = []
        self.delivered = 0

    def state(self) -> VehicleState:
        return self.inner.state()

    def states_since(self, t: float) -> list[VehicleState]:
        return self.inner.states_since(t)

    def send_velocity(self, command: VelocityCommand) -> None:
        due = self.timer.busy_until()
        if due <= self.timeline.now + TIME_EPS:
            self._deliver(command)
            return
        now = self.timeline.now
        self._pending = [e for e in self._pending if e.time > now + TIME_EPS]  # not fired
        self._pending.append(self.timeline.schedule(due, lambda: self._deliver(command)))

    def _deliver(self, command: VelocityCommand) -> None:
        self.inner.send_velocity(command)
        self.delivered += 1

    def _drop_pending(self) -> None:
        for event in self._pending:
            event.cancel()
        self._pending = []

    def takeoff(self, altitude_m: float) -> None:
        self._drop_pending()
        self.inner.takeoff(altitude_m)

    def hold(self) -> None:
        self._drop_pending()
        self.inner.hold()

    def land(self) -> None:
        self._drop_pending()
        self.inner.land()

    def close(self) -> None:
        """The inner vehicle belongs to whoever made it: nothing to release here."""
        self._drop_pending()
