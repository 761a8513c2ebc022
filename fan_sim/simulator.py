"""`fan sim SCENARIO`: the scenario's world as PX4's simulator, on its own, for programs
in other processes (fan's live follower, MAVSDK, QGroundControl) — the way PX4 users run
Gazebo.

    World(external_motors=True) --lockstep--> PX4 SITL  <--UDP 14540/14550-- the follower,
        | every camera tick (paced to the wall clock x --speed)              MAVSDK, QGC
        +--> render --> H.264 RTP --> UDP 5600 (camera.sdp, camera.json in --out)
        +--> ground truth --> truth.jsonl, recording.rrd; summary.json at the end

PX4 comes through the `fan.vehicles` entry point `px4` (sitl.session:Px4Session with
`adapter=False`: no MAVLink vehicle in this process), so fan_sim does not import sitl.

The scenario's clock (the targets' timeline, `world.time`) restarts at 0 when PX4 first
arms: a target that starts moving at 6 s does so 6 s after take-off begins, as in `fan
run --vehicle px4`. The metrics in summary.json are those that ground truth alone gives
(`fan_sim.metrics`' following and tracking errors, the target in view and visible);
what the follower reported (tracked_fraction, ...) is in the follower's own summary.
They are taken over the frames from the first at 80 % of the scenario's altitude to the
last one above 50 % of it (the following; take-off and landing are left out).
"""

from __future__ import annotations

import json
import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from fan_core.io.stream import (
    StreamSender,
    StreamSettings,
    require_av,
    write_intrinsics,
    write_sdp,
)
from fan_core.stop import Interrupted, StopRequest
from fan_core.types import Pose
from fan_sim.metrics import LogHistogram, PolylineDistance
from fan_sim.recording import Recorder, scene_objects
from fan_sim.runner import vehicle_session_factory
from fan_sim.scenario import Scenario
from fan_sim.world import SimFrame, World

TRUTH_FILE = "truth.jsonl"
SDP_FILE = "camera.sdp"
INTRINSICS_FILE = "camera.json"
FOLLOWING_ALTITUDE_SHARE = 0.8  # of the scenario's altitude: scoring starts here
LANDING_SHARE = 0.5  # ... and ends at the last frame above this share of it
LATE_S = 0.1  # a frame rendered this much after its wall-clock time counts as late


class SimulatorSetupError(RuntimeError):
    """`fan sim` cannot start with what it was given (the PX4 build, a setting)."""


@dataclass(frozen=True)
class SimulatorOptions:
    speed: float = 1.0  # simulated seconds per wall-clock second
    duration_s: float | None = None  # scenario seconds after arming; None: until stopped
    px4: bool = True  # False: wait for a PX4 started elsewhere (`--no-px4`)
    px4_build: Path | None = None
    stream: StreamSettings = field(default_factory=StreamSettings)
    record: bool = True
    image_every: int = 10
    connect_timeout_s: float = 60.0
    instance: int = 0  # PX4 instance n: ports 4560 + n, 14540 + n, ...
    stop: StopRequest | None = None
    # Called once PX4 is connected and the stream is up (tests, progress output).
    on_ready: Callable[[], None] | None = None


class Pacer:
    """Keeps simulated time at `speed` x the wall clock from a start point."""

    def __init__(self, speed: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.speed = speed
        self.clock = clock
        self.late_frames = 0
        self.restart(0.0)

    def restart(self, sim_t: float) -> None:
        self._wall0, self._sim0 = self.clock(), sim_t

    def wait_for(self, sim_t: float, stop: StopRequest | None) -> None:
        """Sleep until the wall-clock time of simulated time `sim_t`."""
        due = self._wall0 + (sim_t - self._sim0) / self.speed
        while (left := due - self.clock()) > 0:
            if stop is not None and stop.is_set():
                return
            time.sleep(min(left, 0.05))
        if -left > LATE_S:
            self.late_frames += 1


class TruthMetrics:
    """The ground-truth metrics of fan_sim.metrics for an external follower: the
    vehicle's track against the target's over the following, from the first frame at
    FOLLOWING_ALTITUDE_SHARE of the altitude to the last one above LANDING_SHARE of it
    (PX4 holds its estimate of the altitude: a few decimetres off the truth)."""

    def __init__(self, target_name: str, altitude_m: float) -> None:
        self.target_name = target_name
        self.altitude_m = altitude_m
        # (t, vehicle x, y, height, target x, y, visible, in view) from the first frame
        # at the follow altitude on.
        self._samples: list[tuple[float, float, float, float, float, float, bool, bool]] = []

    def add(self, sim: SimFrame, vehicle: Pose, start_z: float) -> None:
        truth = sim.truth_of(self.target_name)
        in_view = (truth.pixel_count or 0) > 0 if truth.pixel_count is not None \
            else truth.in_view
        self.add_sample(sim.frame.timestamp, vehicle.position, float(vehicle.position[2])
                        - start_z, truth.pose.position, not truth.occluded, in_view)

    def add_sample(self, t: float, vehicle: Any, height: float, target: Any, visible: bool,
                   in_view: bool) -> None:
        """One frame: positions (x, y, ...) in the world, height above the start."""
        if not self._samples and height < FOLLOWING_ALTITUDE_SHARE * self.altitude_m:
            return
        self._samples.append((t, float(vehicle[0]), float(vehicle[1]), height,
                              float(target[0]), float(target[1]), visible, in_view))

    def following(self) -> list[tuple[float, float, float, float, float, float, bool, bool]]:
        """The scored samples: up to the last one above LANDING_SHARE of the altitude."""
        last = max((k for k, s in enumerate(self._samples)
                    if s[3] >= LANDING_SHARE * self.altitude_m), default=-1)
        return self._samples[:last + 1]

    def summary(self) -> dict[str, Any]:
        samples = self.following()
        if not samples:
            return {"frames": 0}
        following, tracking = PolylineDistance(), LogHistogram()
        errors = []
        for _, fx, fy, _, tx, ty, _, _ in samples:
            err = math.hypot(fx - tx, fy - ty)
            errors.append(err)
            tracking.add(err)
            following.add_vertex(tx, ty)
            following.add_point(fx, fy)
        n = len(samples)
        dt = (samples[-1][0] - samples[0][0]) / (n - 1) if n > 1 else 0.0
        visible = sum(s[6] for s in samples)
        in_view = sum(s[6] and s[7] for s in samples)
        return {
            "following_error_mean_m": following.mean(),
            "tracking_error_mean_m": float(np.mean(errors)),
            "tracking_error_p95_m": tracking.quantile(0.95),
            "target_in_view_fraction": in_view / visible if visible else 0.0,
            "visible_time_s": visible * dt,
            "frames": n,
            "following_time_s": n * dt,
        }


def _pose_json(pose: Pose) -> dict[str, list[float]]:
    return {"position": [round(float(x), 4) for x in pose.position],
            "quaternion": [round(float(x), 5) for x in pose.quaternion]}


def truth_record(sim: SimFrame, vehicle: Pose, px4_time: float, armed: bool
                 ) -> dict[str, Any]:
    """One line of truth.jsonl: the frame's time, the vehicle and every target."""
    return {
        "t": round(sim.frame.timestamp, 4), "px4_time": round(px4_time, 4),
        "frame": sim.frame.index, "armed": armed, "vehicle": _pose_json(vehicle),
        "targets": {t.name: {**_pose_json(t.pose), "occluded": t.occluded,
                             "visible_fraction": round(t.visible_fraction, 3),
                             "in_view": t.in_view, "pixel_count": t.pixel_count}
                    for t in sim.truth},
    }


def read_truth(path: Path) -> list[dict[str, Any]]:
    """The records of a truth.jsonl (for metrics after a run)."""
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def truth_metrics(records: list[dict[str, Any]], target_name: str, altitude_m: float
                  ) -> dict[str, Any]:
    """The summary's metrics again from truth.jsonl's records (`read_truth`)."""
    metrics = TruthMetrics(target_name, altitude_m)
    if records:
        start_z = float(records[0]["vehicle"]["position"][2])
        for r in records:
            target = r["targets"][target_name]
            in_view = (target["pixel_count"] or 0) > 0 if target["pixel_count"] is not None \
                else target["in_view"]
            metrics.add_sample(r["t"], r["vehicle"]["position"],
                               float(r["vehicle"]["position"][2]) - start_z,
                               target["position"], not target["occluded"], in_view)
    return metrics.summary()


class _Run:
    """The state of one `fan sim` run, kept so that the summary can be written
    whatever ended it."""

    def __init__(self, scenario: Scenario, out: Path, options: SimulatorOptions) -> None:
        self.scenario, self.out, self.options = scenario, out, options
        self.metrics = TruthMetrics(scenario.target_name, scenario.vehicle.altitude_m)
        self.pacer = Pacer(options.speed)
        self.frames = 0
        self.armed_at_wall: float | None = None
        self.last_frame_wall: float | None = None
        self.started = time.monotonic()
        self.sim_time = 0.0
        self.error: str | None = None
        self.stopped: str | None = None
        self.sender: StreamSender | None = None
        self.late_steps = 0

    def real_time_factor(self) -> float | None:
        """Scenario seconds per wall second since arming (--speed is the target)."""
        t0, t1 = self.armed_at_wall, self.last_frame_wall
        if t0 is None or t1 is None or t1 <= t0:
            return None
        return round(self.sim_time / (t1 - t0), 3)

    def summary(self) -> dict[str, Any]:
        wall = time.monotonic() - self.started
        following = self.armed_at_wall is not None
        sender = self.sender
        return {
            "scenario": self.scenario.scenario.name,
            "vehicle": "px4" if self.options.px4 else "px4 (external)",
            "completed": self.error is None and self.stopped is None,
            "stopped": self.stopped,
            "error": self.error,
            "speed": self.options.speed,
            "armed": following,
            "sim_duration_s": round(self.sim_time, 3),
            "wall_time_s": round(wall, 3),
            "real_time_factor": self.real_time_factor(),
            "frames_streamed": self.frames,
            "late_frames": self.pacer.late_frames,
            "lockstep_late_steps": self.late_steps,
            "stream": None if sender is None else {
                "url": self.options.stream.url, "bytes": sender.bytes_sent,
                "encode_ms_per_frame": round(1000 * sender.encode_s / max(sender.frames, 1), 3),
            },
            **self.metrics.summary(),
        }


def run_simulator(scenario: Scenario, out: Path, options: SimulatorOptions) -> dict[str, Any]:
    """Serve the scenario's world until stopped (or `duration_s` after arming); write
    summary.json whatever ended it. Returns the summary; errors propagate after."""
    factory = vehicle_session_factory("px4")
    require_av()  # before PX4 starts: the stream needs PyAV
    out.mkdir(parents=True, exist_ok=True)
    world = World(scenario, external_motors=True)
    try:
        session = factory(world, out / "px4", options.px4_build, adapter=False,
                          launch=options.px4, connect_timeout_s=options.connect_timeout_s,
                          instance=options.instance)
    except RuntimeError as exc:  # the build folder, a setting: nothing has started
        world.close()
        raise SimulatorSetupError(str(exc)) from exc
    run = _Run(scenario, out, options)
    try:
        with world, session:
            world.set_stepper(session.step)
            _serve(world, session, run)
    except KeyboardInterrupt as exc:
        # Ctrl-C before the loop polled, or SIGTERM, which PX4's launcher turns into
        # KeyboardInterrupt("signal 15") while PX4 runs: a stop like any other.
        signum = exc.signum if isinstance(exc, Interrupted) else \
            signal.SIGTERM if str(exc) == f"signal {int(signal.SIGTERM)}" else signal.SIGINT
        run.stopped = signal.Signals(signum).name
        if options.stop is not None:
            options.stop.set(run.stopped, int(signum))
    except BaseException as exc:
        run.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        raise
    finally:
        if run.stopped is None and options.stop is not None and options.stop.is_set():
            run.stopped = options.stop.reason
        summary = run.summary()
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _serve(world: World, session: Any, run: _Run) -> None:
    options, out, cam = run.options, run.out, run.scenario.camera
    stop = options.stop
    write_sdp(out / SDP_FILE, options.stream.host, options.stream.port)
    write_intrinsics(out / INTRINSICS_FILE, world.intrinsics, stream=options.stream.url,
                     rate_hz=cam.rate_hz)
    recorder = Recorder(out / "recording.rrd", f"{run.scenario.scenario.name} (fan sim)",
                        image_every=options.image_every) if options.record else None
    start_z = float(world.vehicle_pose().position[2])
    try:
        with StreamSender(options.stream, cam.width, cam.height) as sender, \
                open(out / TRUTH_FILE, "w") as truth_file:
            run.sender = sender
            if recorder is not None:
                recorder.log_scene(scene_objects(world))
                recorder.log_intrinsics(world.intrinsics)
            if options.on_ready is not None:
                options.on_ready()
            if stop is not None:
                stop.polled = True  # from here a signal only asks the loop to stop
            run.pacer.restart(world.time)
            while stop is None or not stop.is_set():
                if run.armed_at_wall is None and session.armed:
                    session.restart_scenario()  # the scenario's clock starts at arming
                    run.armed_at_wall = time.monotonic()
                    run.pacer.restart(world.time)
                if options.duration_s is not None and run.armed_at_wall is not None \
                        and world.next_frame_time() > options.duration_s:
                    break
                run.pacer.wait_for(world.next_frame_time(), stop)
                # No segmentation render: occlusion and "in view" come from rays and the
                # projection (TargetTruth), at half the rendering cost of a frame.
                sim = world.advance_frame(segmentation=False)
                _frame(world, session, run, sim, sender, truth_file, recorder, start_z)
    finally:
        if recorder is not None:
            recorder.close()


def _frame(world: World, session: Any, run: _Run, sim: SimFrame, sender: StreamSender,
           truth_file: IO[str], recorder: Recorder | None, start_z: float) -> None:
    sender.send(sim.frame.image, sim.frame.timestamp)
    run.frames += 1
    run.sim_time = world.time
    run.last_frame_wall = time.monotonic()
    run.late_steps = int(session.bridge.late_steps)
    if run.armed_at_wall is None:
        return  # ground truth from arming on: the scenario's clock starts there
    vehicle = world.vehicle_pose()
    armed = bool(session.armed)
    truth_file.write(json.dumps(truth_record(sim, vehicle, session.bridge.px4_time, armed))
                     + "\n")
    run.metrics.add(sim, vehicle, start_z)
    if recorder is not None:
        target = sim.truth_of(run.scenario.target_name)
        recorder.log_step(sim.frame, vehicle, {t.name: t.pose for t in sim.truth},
                          "armed" if armed else "disarmed",
                          {"truth/height_m": float(vehicle.position[2]) - start_z,
                           "truth/visible_fraction": target.visible_fraction,
                           "truth/tracking_error_m": float(np.hypot(
                               *(vehicle.position[:2] - target.pose.position[:2])))})
