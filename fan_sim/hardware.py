"""`fan run --vehicle mavlink`: fly a real vehicle (or a SITL started elsewhere) over
MAVLink with a live camera — fan_core's mission with `MavlinkVehicle`,
`LatestFrameReader` and the wall clock (fan_core.live).

The scenario file supplies the queries, the camera model (`[camera]`), the servo and
tracking settings and the follow altitude; its world and targets are ignored. Relative
query paths are taken from the scenario file's folder, as in simulation. Everything that
can be checked on the ground is, before the vehicle arms: the queries (files, pixels,
boxes; simulated `on` clicks are refused), the perception models, the connection string,
that a camera given as a path exists, `--out`, and a first camera frame of the configured
size.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from fan_core.control.servo import CameraMount
from fan_core.follower import FollowerStep
from fan_core.io.stream import open_camera
from fan_core.live import check_camera, live_mission, live_options
from fan_core.mission import Mission, MissionObserver, MissionReport
from fan_core.perception.factory import build_models
from fan_core.perception.pipeline import TargetPipeline
from fan_core.preflight import PreflightError, check_models, check_queries
from fan_core.stop import StopRequest
from fan_core.types import CameraIntrinsics, Frame
from fan_core.vehicle.base import Vehicle
from fan_sim.recording import Recorder
from fan_sim.scenario import Scenario


@dataclass(frozen=True)
class LiveRunOptions:
    connect: str  # MAVLink connection string (docs/hardware.md)
    camera: str  # camera index, device, stream URL, RTP stream (udp://, .sdp) or video file
    record: bool = True
    image_every: int = 3
    watchdog_s: float | None = None
    stop: StopRequest | None = None


class LiveRecording(MissionObserver):
    """Logs what the vehicle and perception saw: there is no ground truth here. The
    camera pose is the one the follower used (telemetry and the mount)."""

    def __init__(self, recorder: Recorder, vehicle: Vehicle, mount: CameraMount) -> None:
        self.recorder = recorder
        self.vehicle = vehicle
        self.mount = mount

    def on_reference(self, frame: Frame, perception: TargetPipeline) -> None:
        self.recorder.log_intrinsics(frame.intrinsics)

    def on_step(self, frame: Frame, step: FollowerStep) -> None:
        vs = self.vehicle.state()
        posed = replace(frame, camera_pose=self.mount.camera_pose(vs.position, vs.quaternion))
        target = step.perception.target if step.perception is not None else None
        command = step.command
        scalars = {
            "servo_error_m": float(np.linalg.norm(step.error))
            if step.error is not None else np.nan,
            "command/vx": float(command.velocity[0]) if command else np.nan,
            "command/vy": float(command.velocity[1]) if command else np.nan,
            "command/vz": float(command.velocity[2]) if command else np.nan,
        }
        self.recorder.log_step(posed, vs.position, {}, step.state.value, scalars, target)


def check_live_inputs(scenario: Scenario) -> None:
    """The queries can be used on a live camera (raises PreflightError)."""
    cam = scenario.camera
    base_dir = scenario.source.parent if scenario.source is not None else None
    check_queries(scenario.perception.queries, (cam.width, cam.height), base_dir,
                  object_queries=False)


def check_camera_source(source: str) -> None:
    """A camera given as a path exists (raises PreflightError); an index or a URL is
    tried when the run opens it."""
    if not source.isdigit() and "://" not in source and not Path(source).exists():
        raise PreflightError(
            f"--camera {source!r} does not exist; give a camera index (0), a device path "
            f"(/dev/video0), a stream URL (rtsp://HOST:PORT/PATH) or a video file")


def run_live(scenario: Scenario, out: Path, options: LiveRunOptions) -> dict[str, Any]:
    """Fly the mission; write summary.json (always, once started) and recording.rrd.
    Returns the summary; errors propagate after it is written."""
    from fan_core.vehicle.mavlink import MavlinkSettings, MavlinkVehicle

    check_live_inputs(scenario)
    settings = MavlinkSettings(connection=options.connect)  # a bad --connect: exit 2 here
    check_camera_source(options.camera)
    config = scenario.follower_config()
    models = build_models(config)  # a bad checkpoint fails before anything is written
    check_models(config.perception.queries, models)
    cam, sc = scenario.camera, scenario.scenario
    intrinsics = CameraIntrinsics.from_fovy(cam.fovy_deg, cam.width, cam.height)
    mount = CameraMount.downward()  # docs/hardware.md: straight down, image top forward
    out.mkdir(parents=True, exist_ok=True)
    mission_options = live_options(
        scenario.vehicle.altitude_m, sc.duration_s,
        query_base_dir=scenario.source.parent if scenario.source is not None else None,
        wall_limit_s=options.watchdog_s)
    started = time.monotonic()
    mission: Mission | None = None
    error: str | None = None
    recorder = Recorder(out / "recording.rrd", "live", image_every=options.image_every) \
        if options.record else None
    try:
        with open_camera(options.camera, intrinsics) as reader, \
                MavlinkVehicle(settings) as vehicle:
            observers = [LiveRecording(recorder, vehicle, mount)] if recorder else []
            mission = live_mission(vehicle, reader, config, mission_options, mount=mount,
                                   observers=observers, stop=options.stop, models=models)
            check_camera(reader)
            mission.run()
    except BaseException as exc:
        error = f"{type(exc).__name__}: {exc}"
        raise
    finally:
        if recorder is not None:
            recorder.close()
        summary = _summary(scenario, mission.report if mission is not None else None,
                           time.monotonic() - started, error, options.stop)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _summary(scenario: Scenario, report: MissionReport | None, wall: float,
             error: str | None, stop: StopRequest | None) -> dict[str, Any]:
    frames = report.frames if report is not None else 0
    tracked = report.tracked_frames if report is not None else 0
    return {
        "scenario": scenario.scenario.name,
        "vehicle": "mavlink",
        "completed": bool(report is not None and report.completed),
        "stopped": report.stopped if report is not None else (stop.reason if stop and
                                                               stop.is_set() else None),
        "error": error,
        "frames": frames,
        "wall_time_s": round(wall, 3),
        "fps": round(frames / wall, 2) if wall > 0 else 0.0,
        "tracked_fraction": round(tracked / frames, 4) if frames else 0.0,
        "follower_states": dict(report.follower_states) if report is not None else {},
    }
