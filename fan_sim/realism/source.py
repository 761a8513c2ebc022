"""The simulator's frame source with perception latency, a lossy link and camera faults.

Each call of `next_frame` is perception becoming free: at `PerceptionTimer.busy_until()`
(the start of the last frame plus its latency). It takes what the latest-frame reader on
the drone would hold then (`FrameArrivals.choose`): the newest frame that has arrived,
the ones before it replaced unseen, or else it waits for the next to arrive. That frame
is rendered at its capture time (its timestamp), the camera faults applied, and time
goes on to when perception starts on it; there the follower reads the vehicle's state
(for the prior). When the follower has the result (`result_ready`) time goes on to the
start plus the frame's latency, where it reads the state again, casts the target and
sends its command, as on the drone; a command sent earlier `DelayedCommands` holds
until then.

Frames are rendered only when perception will take them. A frame still in transit while
time passes its capture (a transport latency) is rendered then: with a latency known in
advance the next frame is known, with `measured` (or a staged latency, which depends on
what perception does with the frame) every frame in transit is rendered and
the unused ones are thrown away.

With no latency, no transport, no losses and no faults, this gives exactly the frames and
times of the plain `SimFrameSource`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from functools import partial

from fan_core.types import Frame, Pose
from fan_sim.frame_source import SimFrameSource, _check_reached, _for_core
from fan_sim.realism.camera import CameraFaults, camera_motion
from fan_sim.realism.latency import PerceptionTimer
from fan_sim.realism.link import FrameArrivals
from fan_sim.realism.timeline import TIME_EPS, CostMeter, Timeline
from fan_sim.world import SimFrame, World


@dataclass(frozen=True)
class Take:
    """One frame perception takes: camera frame `k`, started on at `start`, taking
    `latency` (None: known once the frame is processed, measured or staged), and what
    the link and the buffer did before it."""

    k: int
    start: float
    latency: float | None
    lost: int  # frames since the last take that the link lost
    replaced: int  # frames since the last take that arrived and were replaced unseen


class RealismFrameSource(SimFrameSource):
    def __init__(self, world: World, timeline: Timeline, timer: PerceptionTimer,
                 arrivals: FrameArrivals, faults: CameraFaults | None = None,
                 meter: CostMeter | None = None, segmentation: bool = True) -> None:
        super().__init__(world, segmentation)
        self.timeline = timeline
        self.timer = timer
        self.arrivals = arrivals
        self.faults = faults
        self.meter = meter or CostMeter()
        self._taken: Take | None = None  # the frame perception took last
        self._until = float("inf")  # the end of the run (the last next_frame's bound)
        self._plan: deque[Take] = deque()  # the takes after it, when known in advance
        self._rendered: dict[int, tuple[SimFrame, Pose]] = {}  # frames rendered ahead
        self._scheduled: set[int] = set()  # frames whose rendering ahead is scheduled
        self._pose: Pose | None = None
        # Counts for the summary.
        self.processed = 0
        self.lost = 0  # by the link
        self.replaced = 0  # arrived while perception was busy, replaced unseen
        self.rendered = 0  # incl. the reference frame and frames rendered ahead

    # -- FrameSource ---------------------------------------------------------------------
    def reference_frame(self) -> Frame:
        sim, pose = self._render(self.arrivals.first_tick(self.world.time), segmentation=False)
        self.last, self._pose = sim, pose
        return _for_core(sim)

    def next_frame(self, until: float) -> Frame | None:
        self._until = until
        with self.meter.measure("schedule"):
            take = self._plan.popleft() if self._plan else self._choose()
        if take.start >= until - 1e-9:
            self._idle_until(until)
            return None
        frame = self._rendered.pop(take.k, None)
        if frame is None:
            frame = self._render_at_capture(take.k)
        self._rendered = {j: f for j, f in self._rendered.items() if j > take.k}
        with self.meter.measure("schedule"):
            self._render_ahead(take, take.start)
        self.timeline.advance(take.start)
        _check_reached(self.world, take.start, "waiting for perception")
        self.timer.start(take.start, take.latency)
        self.lost += take.lost
        self.replaced += take.replaced
        self.processed += 1
        self._taken = take
        self.last, self._pose = frame
        return _for_core(frame[0])

    def result_ready(self, frame: Frame) -> None:
        """Perception's result for the frame taken last exists: time goes on to then (the
        frames the camera takes meanwhile rendered at their capture), so the follower
        reads the vehicle's state, casts the target and commands when it would on the
        drone, with the telemetry of the meantime. A result due after the run's end is not
        waited for past it (a 10 s latency kept a 2 s run going for 10 s): time stops at
        the end, where the run ends."""
        take = self._taken
        if take is None or self.last is None or self.last.frame.index != frame.index:
            return
        due = min(self.timer.busy_until(), self._until)
        if due <= self.world.time + TIME_EPS:
            return
        with self.meter.measure("schedule"):
            if take.latency is None and not self._plan:
                # Measured or staged: known now, and with it the next take.
                self._plan.append(self._take_after(take.k, due))
            self._render_ahead(take, due)
        self.timeline.advance(due)
        _check_reached(self.world, due, "waiting for perception's result")

    def last_vehicle_pose(self) -> Pose:
        """The vehicle's true pose when the last frame was taken (metrics pair it with the
        target's truth of that frame)."""
        return self._pose if self._pose is not None else self.world.vehicle_pose()

    def counts(self) -> dict[str, int]:
        return {"frames_processed": self.processed, "frames_lost": self.lost,
                "frames_replaced": self.replaced, "frames_rendered": self.rendered}

    # -- which frame, when ---------------------------------------------------------------
    def _choose(self) -> Take:
        """The next take, from where perception is now (free at its busy time)."""
        free_at = max(self.timer.busy_until(), self.world.time)
        after = self._taken.k if self._taken is not None else \
            self.arrivals.last_tick_before(self.world.time)
        return self._take_after(after, free_at)

    def _take_after(self, after: int, free_at: float) -> Take:
        k, start, replaced = self.arrivals.choose(after, free_at)
        lost = self.arrivals.lost_between(after, k)
        latency = self.timer.latency.draw() if self.timer.latency.known_in_advance else None
        return Take(k, start, latency, lost, len(replaced))

    def _render_ahead(self, take: Take, until: float) -> None:
        """Schedule the rendering of the frames perception takes later but that the
        camera takes before `until` (the take's start, then its result), while time
        passes them (frames in transit)."""
        capture = self.arrivals.capture_time
        ahead: list[int] = []
        if take.latency is not None:
            # Latencies known in advance: the takes to come are known too.
            last = self._plan[-1] if self._plan else take
            while capture(last.k) < until - TIME_EPS:
                assert last.latency is not None
                last = self._take_after(last.k, last.start + last.latency)
                self._plan.append(last)
            ahead = [t.k for t in self._plan if capture(t.k) < until - TIME_EPS]
        else:
            # Measured or staged: any frame in transit from the next take on (known once
            # this one's result exists) may be taken; render them all.
            j = self._plan[0].k if self._plan else take.k + 1
            while capture(j) < until - TIME_EPS:
                if not self.arrivals.lost(j):
                    ahead.append(j)
                j += 1
        for j in ahead:
            if j not in self._scheduled:
                self._scheduled.add(j)
                self.timeline.schedule(capture(j), partial(self._keep, j))
        self._scheduled = {j for j in self._scheduled if j > take.k}

    # -- rendering -----------------------------------------------------------------------
    def _render_at_capture(self, k: int) -> tuple[SimFrame, Pose]:
        t = self.arrivals.capture_time(k)
        if t < self.world.time - 1.5 * self.world.physics_dt:
            raise RuntimeError(f"RealismFrameSource: frame {k} (taken at t = {t:.4f} s) was "
                               f"not rendered ahead and time is already {self.world.time:.4f} "
                               f"s; this is a bug of the frame scheduling")
        self.timeline.advance(t)
        _check_reached(self.world, t, "rendering a frame")
        return self._render(k)

    def _keep(self, k: int) -> None:
        self._rendered[k] = self._render(k)

    def _render(self, k: int, segmentation: bool | None = None) -> tuple[SimFrame, Pose]:
        """Camera frame k, now (the world is at its capture time)."""
        seg = self.segmentation if segmentation is None else segmentation
        sim = self.world.render(segmentation=seg)
        pose = self.world.vehicle_pose()
        self.rendered += 1
        if self.faults is not None:
            with self.meter.measure("camera"):
                motion = camera_motion(self.world) if self.faults.wants_motion else None
                image = self.faults.apply(sim.frame.image, k, motion)
                sim = replace(sim, frame=replace(sim.frame, image=image))
        return sim, pose

    def _idle_until(self, until: float) -> None:
        """No frame before `until`: time goes on to the last camera tick before it, where
        the plain source would have left the world."""
        last = self.arrivals.capture_time(self.arrivals.last_tick_before(until))
        if last > self.world.time:
            self.timeline.advance(last)
            _check_reached(self.world, last, "waiting for a frame")
