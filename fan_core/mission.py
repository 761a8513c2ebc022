"""The mission, written once: check on the ground, take off, encode the queries on a
reference frame at altitude, follow (and lose, and find again), land.

    mission = Mission(vehicle, source, clock, config, options, mount=mount,
                      observers=[recorder])
    report = mission.run()

The same loop flies every path; only what it is given differs:

    hardware     LatestFrameReader          WallClock          MavlinkVehicle
    PX4 SITL     sim frame source           simulated clock    MavlinkVehicle
                                            (lockstep bridge)
    in-process   sim frame source           simulated clock    SimVehicle

The camera pose that perception and the servo use always comes from the vehicle's state
and the `CameraMount` (the frame source gives none). Observers see what happens
(`MissionObserver`): metrics and recording watch the loop, they do not drive it.

Ending early: `stop()` (or a `StopRequest` set by a signal handler, fan_core.stop) ends
following at the next frame; with `land_on_abort` the vehicle then lands (hardware),
without it the mission just ends (simulation: nothing to bring down safely). The same
happens after an error while airborne. A vehicle failsafe ends the mission with an
error and no landing request: the autopilot is in charge then.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Protocol

from fan_core.clock import Clock
from fan_core.config import FollowerConfig, QuerySpec
from fan_core.control.servo import CameraMount
from fan_core.follower import Follower, FollowerState, FollowerStep
from fan_core.perception.factory import PerceptionModels, build_models, build_pipeline
from fan_core.perception.pipeline import TargetPipeline
from fan_core.preflight import check_models, check_queries
from fan_core.stop import StopRequest
from fan_core.types import CameraIntrinsics, Frame
from fan_core.vehicle.base import Vehicle

# Waits or frames in a row after which a clock that does not advance is an error. One
# is legitimate (a frame at the very time of the reference frame); a stuck simulation
# makes every one of them.
STALL_LIMIT = 3


class MissionError(RuntimeError):
    """The mission could not go on (take-off failed, failsafe, stuck clock, watchdog)."""


class FrameSource(Protocol):
    """Where frames come from: a live camera, or the simulator's renderer."""

    @property
    def intrinsics(self) -> CameraIntrinsics: ...

    def reference_frame(self) -> Frame:
        """The frame the queries are given on (the first at the follow altitude)."""
        ...

    def next_frame(self, until: float) -> Frame | None:
        """The next frame, or None when it would come at or after `until` (a time of
        the mission's clock). A source that cannot deliver raises, saying why."""
        ...

    def result_ready(self, frame: Frame) -> None:
        """Perception's result for `frame` exists. Live, time went on while it ran; a
        simulator lets perception's latency pass here, so that what the follower does
        next (read the vehicle's state, cast the target, command) happens when it would
        on the drone."""
        ...


class MissionPhase(str, Enum):
    PREFLIGHT = "preflight"  # inputs and models checked on the ground
    TAKEOFF = "takeoff"
    FOLLOW = "follow"  # from the reference frame on
    LANDING = "landing"
    DONE = "done"  # the mission returned (completed or stopped)


class MissionObserver:
    """What a mission reports while it runs. Subclass and override what you need; every
    method here does nothing."""

    def on_phase(self, phase: MissionPhase, t: float) -> None:
        """The mission entered `phase` at time `t` of its clock."""

    def on_reference(self, frame: Frame, perception: TargetPipeline) -> None:
        """The queries were encoded on `frame`; `perception` is the pipeline that follows
        (a human in the loop gives it clicks: provide_click / provide_box)."""

    def on_step(self, frame: Frame, step: FollowerStep) -> None:
        """One frame of following went through the follower."""


# Resolves the queries that name objects (`on`) on the reference frame: the simulator's
# simulated user click. Hardware has none, and such queries are refused there.
QueryResolver = Callable[[Sequence[QuerySpec], Frame], Sequence[QuerySpec]]


@dataclass(frozen=True)
class MissionOptions:
    altitude_m: float
    duration_s: float  # of following, in the clock's seconds
    takeoff_timeout_s: float = 30.0
    landing_timeout_s: float = 30.0
    poll_interval_s: float = 0.05  # between vehicle polls while taking off and landing
    land: bool = True  # land at the end (False: end in the air, for tests)
    land_on_abort: bool = True  # land after a stop or an error while airborne
    wall_limit_s: float | None = None  # watchdog on the whole mission's wall time
    query_base_dir: Path | None = None  # relative query paths (the scenario's folder)


@dataclass
class MissionReport:
    """Where the mission got to; readable at any time (also after an error)."""

    phase: MissionPhase = MissionPhase.PREFLIGHT
    completed: bool = False
    stopped: str | None = None  # why it was stopped early (e.g. "SIGINT")
    follow_started_s: float | None = None
    follow_ended_s: float | None = None
    frames: int = 0  # frames followed
    tracked_frames: int = 0  # of those, in state FOLLOW
    follower_states: dict[str, int] = field(default_factory=dict)


class Mission:
    def __init__(
        self,
        vehicle: Vehicle,
        source: FrameSource,
        clock: Clock,
        config: FollowerConfig,
        options: MissionOptions,
        *,
        mount: CameraMount | None = None,
        observers: Sequence[MissionObserver] = (),
        resolve_queries: QueryResolver | None = None,
        models: PerceptionModels | None = None,
        stop: StopRequest | None = None,
        wall_clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.vehicle = vehicle
        self.source = source
        self.clock = clock
        self.config = config
        self.options = options
        self.observers = list(observers)
        self.resolve_queries = resolve_queries
        self.stop_request = stop or StopRequest()
        self.follower = Follower(vehicle, None, config.servo, options.altitude_m, mount=mount,
                                 result_ready=source.result_ready)
        self.report = MissionReport()
        self._models = models
        self._wall = wall_clock
        self._wall_start = wall_clock()
        self._latest = float("-inf")
        self._stalls = 0

    def stop(self, reason: str = "stop requested") -> None:
        """End following at the next frame (thread-safe)."""
        self.stop_request.set(reason)

    # -- the mission -------------------------------------------------------------------
    def run(self) -> MissionReport:
        """Fly the mission; returns the report, raises MissionError (or the error of a
        vehicle, a frame source or perception) when it cannot go on."""
        self.stop_request.polled = True
        self._wall_start = self._wall()
        self._latest, self._stalls = self.clock.now(), 0
        models = self._preflight()
        if self._stopped():
            return self._end()
        try:
            self._enter(MissionPhase.TAKEOFF)
            self.follower.start()
            if self._wait_for(FollowerState.ACQUIRE, self.options.takeoff_timeout_s,
                              "take off", honour_stop=True):
                self._encode_queries(models)
                self._follow()
        except BaseException as err:
            if self.options.land_on_abort:
                self._land_after_abort(err)
            raise
        if self._stopped() and not self.options.land_on_abort:
            return self._end()
        if self.options.land or self._stopped():
            self._land()
        self.report.completed = not self._stopped()
        return self._end()

    def _preflight(self) -> PerceptionModels:
        """Everything that can be checked on the ground: a bad input never flies."""
        self._enter(MissionPhase.PREFLIGHT)
        perception = self.config.perception
        k = self.source.intrinsics
        check_queries(perception.queries, (k.width, k.height), self.options.query_base_dir,
                      object_queries=self.resolve_queries is not None)
        models = self._models or build_models(self.config)
        check_models(perception.queries, models)
        return models

    def _encode_queries(self, models: PerceptionModels) -> None:
        reference = self.source.reference_frame()
        queries: Sequence[QuerySpec] = self.config.perception.queries
        if self.resolve_queries is not None:
            queries = self.resolve_queries(queries, reference)
        pipeline = build_pipeline(self.config, reference.image, tuple(queries),
                                  base_dir=self.options.query_base_dir, models=models)
        self.follower.perception = pipeline
        for o in self.observers:
            o.on_reference(reference, pipeline)

    def _follow(self) -> None:
        self._enter(MissionPhase.FOLLOW)
        start = self.report.follow_started_s = self.clock.now()
        end = start + self.options.duration_s
        try:
            while not self._stopped():
                self._check_watchdog("follow")
                frame = self.source.next_frame(until=end)
                if frame is None:
                    break
                self._check_time("follow")
                step = self.follower.on_frame(frame)
                self._count(step)
                for o in self.observers:
                    o.on_step(frame, step)
                if step.state is FollowerState.FAILSAFE:
                    raise MissionError("the vehicle went into failsafe while following (link "
                                       "lost or autopilot failsafe); the follower stopped "
                                       "commanding")
        finally:
            self.report.follow_ended_s = self.clock.now()

    def _land(self) -> None:
        self._enter(MissionPhase.LANDING)
        self.follower.finish()
        self._wait_for(FollowerState.DONE, self.options.landing_timeout_s, "land",
                       honour_stop=False)

    def _land_after_abort(self, error: BaseException) -> None:
        """Bring an airborne vehicle down after `error`, which stays the error reported
        (a failure to land is added to it as a note)."""
        if self.follower.state in (FollowerState.IDLE, FollowerState.DONE,
                                   FollowerState.FAILSAFE):
            return
        try:
            self._land()
        except Exception as exc:  # noqa: BLE001 - reported with the original error
            error.add_note(f"then landing failed too: {exc}")

    def _end(self) -> MissionReport:
        self._enter(MissionPhase.DONE)
        return self.report

    # -- helpers -----------------------------------------------------------------------
    def _enter(self, phase: MissionPhase) -> None:
        self.report.phase = phase
        now = self.clock.now()
        for o in self.observers:
            o.on_phase(phase, now)

    def _stopped(self) -> bool:
        if self.stop_request.is_set() and self.report.stopped is None:
            self.report.stopped = self.stop_request.reason or "stop requested"
        return self.stop_request.is_set()

    def _wait_for(self, state: FollowerState, timeout_s: float, what: str,
                  honour_stop: bool) -> bool:
        """Poll the follower until `state`, letting the clock run; False when stopped."""
        clock, follower = self.clock, self.follower
        deadline = clock.now() + timeout_s
        while follower.poll() is not state:
            if follower.state is FollowerState.FAILSAFE:
                raise MissionError(f"the vehicle went into failsafe while trying to {what}")
            if honour_stop and self._stopped():
                return False
            now = clock.now()
            if now > deadline:
                raise MissionError(
                    f"the vehicle did not {what} within {timeout_s:.0f} s (follower state "
                    f"{follower.state.value}, vehicle mode {self.vehicle.state().mode.value})")
            if honour_stop:  # landing is bounded by its own timeout: never cut it short
                self._check_watchdog(what)
            clock.wait_until(now + self.options.poll_interval_s)
            self._check_time(what)
        return True

    def _check_time(self, what: str) -> None:
        """The clock must advance: a simulation whose physics reset on every step (MuJoCo
        does so when they become unstable) would otherwise wait forever."""
        now = self.clock.now()
        if now > self._latest:
            self._latest, self._stalls = now, 0
            return
        self._stalls += 1
        if self._stalls >= STALL_LIMIT:
            raise MissionError(
                f"time stopped advancing at t = {now:.3f} s while trying to {what} "
                f"({self._stalls} waits in a row without progress); the clock or the "
                f"simulation behind it is stuck")

    def _check_watchdog(self, what: str) -> None:
        limit = self.options.wall_limit_s
        if limit is None:
            return
        elapsed = self._wall() - self._wall_start
        if elapsed > limit:
            raise MissionError(
                f"the run exceeded its wall-clock watchdog of {limit:g} s while trying to "
                f"{what} (at t = {self.clock.now():.2f} s of its clock); if it is merely "
                f"slow, raise the limit (fan run --watchdog S)")

    def _count(self, step: FollowerStep) -> None:
        r = self.report
        r.frames += 1
        r.tracked_frames += step.state is FollowerState.FOLLOW
        r.follower_states[step.state.value] = r.follower_states.get(step.state.value, 0) + 1
