"""Following on a live vehicle: a live camera source and any `Vehicle` (MAVLink, usually).

The same Follower and perception pipeline as in simulation, paced by the camera: each
loop takes the newest frame (older ones are dropped by the reader), runs the follower
on it and hands the step to `on_step` (the CLI logs it to rerun). There is no ground
truth here, so the summary reports what the vehicle and perception saw.

Abort: `stop()` (the CLI calls it on Ctrl-C) ends following and lands; the vehicle's own
failsafes (PX4: offboard loss -> COM_OBL_RC_ACT) cover a process that dies outright.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from fan_core.config import FollowerConfig, QuerySpec
from fan_core.follower import Follower, FollowerState, FollowerStep
from fan_core.io.video import LatestFrameReader
from fan_core.perception.factory import build_models, build_pipeline
from fan_core.types import Frame
from fan_core.vehicle.base import Vehicle


class LiveRunError(RuntimeError):
    """The live run could not proceed; the message says what to check."""


@dataclass(frozen=True)
class LiveOptions:
    altitude_m: float
    duration_s: float
    takeoff_timeout_s: float = 90.0
    landing_timeout_s: float = 90.0
    frame_timeout_s: float = 2.0
    land: bool = True


def check_live_queries(queries: Sequence[QuerySpec]) -> None:
    """Queries that name simulated objects (`on`) cannot be used on a live camera."""
    for q in queries:
        if q.on is not None:
            raise LiveRunError(
                f"query {q.label!r} clicks on the simulated object {q.on!r}; on a live camera "
                f"give pixel = [u, v] or box = [x0, y0, x1, y1] on the first frame at "
                f"altitude, an example image, or a text query")


class LiveFollower:
    """Take off, encode the queries on the first frame at altitude, follow, land."""

    def __init__(self, vehicle: Vehicle, reader: LatestFrameReader, config: FollowerConfig,
                 options: LiveOptions, clock: Callable[[], float] = time.monotonic) -> None:
        check_live_queries(config.perception.queries)
        self.vehicle = vehicle
        self.reader = reader
        self.config = config
        self.options = options
        self.clock = clock
        self.follower = Follower(vehicle, None, config.servo, options.altitude_m)
        self.states: dict[str, int] = {}
        self.frames = 0
        self.tracked = 0
        self._stop = threading.Event()

    def stop(self) -> None:
        """End following at the next frame and land (thread- and signal-safe)."""
        self._stop.set()

    def run(self, on_step: Callable[[Frame, FollowerStep], None] | None = None
            ) -> dict[str, Any]:
        started = self.clock()
        models = build_models(self.config)  # on the ground: a bad checkpoint never flies
        try:
            self.follower.start()
            self._wait_for(FollowerState.ACQUIRE, self.options.takeoff_timeout_s, "take off")
            reference = self._next_frame()
            self.follower.perception = build_pipeline(self.config, reference.image,
                                                      models=models)
            end = self.clock() + self.options.duration_s
            while self.clock() < end and not self._stop.is_set():
                frame = self._next_frame()
                step = self.follower.on_frame(frame)
                self._count(step)
                if on_step is not None:
                    on_step(frame, step)
                if step.state is FollowerState.FAILSAFE:
                    raise LiveRunError("the vehicle reported a failsafe (link lost or "
                                       "autopilot failsafe); the follower stopped commanding")
        finally:
            if self.options.land and self.follower.state is not FollowerState.FAILSAFE:
                self.follower.finish()
                self._wait_for(FollowerState.DONE, self.options.landing_timeout_s, "land",
                               honour_stop=False)
        wall = self.clock() - started
        return {"frames": self.frames, "wall_time_s": round(wall, 3),
                "fps": round(self.frames / wall, 2) if wall > 0 else 0.0,
                "tracked_fraction": round(self.tracked / self.frames, 4) if self.frames else 0.0,
                "follower_states": self.states}

    def _count(self, step: FollowerStep) -> None:
        self.frames += 1
        self.tracked += step.state is FollowerState.FOLLOW
        self.states[step.state.value] = self.states.get(step.state.value, 0) + 1

    def _next_frame(self) -> Frame:
        frame = self.reader.read(timeout_s=self.options.frame_timeout_s)
        if frame is None:
            raise LiveRunError(f"no camera frame from {self.reader.source!r} within "
                               f"{self.options.frame_timeout_s} s; check the stream URL / "
                               f"device and that it is streaming")
        return frame

    def _wait_for(self, state: FollowerState, timeout_s: float, what: str,
                  honour_stop: bool = True) -> None:
        deadline = self.clock() + timeout_s
        while self.follower.poll() is not state:
            if self.follower.state is FollowerState.FAILSAFE:
                raise LiveRunError(f"the vehicle went into failsafe while trying to {what}")
            if honour_stop and self._stop.is_set():
                raise LiveRunError(f"stopped by the user while trying to {what}")
            if self.clock() > deadline:
                raise LiveRunError(f"the vehicle did not {what} within {timeout_s:.0f} s "
                                   f"(vehicle mode {self.vehicle.state().mode.value})")
            time.sleep(0.05)
