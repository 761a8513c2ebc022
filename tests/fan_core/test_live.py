"""Live following: the mission with a video source, the wall clock and a vehicle that
flies on it, the whole take-off/follow/land."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from fan_core.config import FollowerConfig, PerceptionConfig, QuerySpec, ServoConfig
from fan_core.follower import FollowerStep
from fan_core.io.video import LatestFrameReader
from fan_core.live import fly_live, live_options
from fan_core.mission import MissionObserver
from fan_core.preflight import PreflightError
from fan_core.stop import StopRequest
from fan_core.types import CameraIntrinsics, FlightMode, Frame
from fan_core.vehicle.kinematic import KinematicVehicle

K = CameraIntrinsics.from_fovy(60.0, 160, 120)
SQUARE = (110, 30)  # (u, v) of the red square: right of and above the image centre


def _video(path: Path, frames: int = 120) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (160, 120))
    for _ in range(frames):
        img = np.full((120, 160, 3), (60, 140, 60), np.uint8)  # BGR green ground
        u, v = SQUARE
        img[v - 6:v + 6, u - 6:u + 6] = (30, 30, 220)  # red square
        writer.write(img)
    writer.release()
    return path


def _config(queries: tuple[QuerySpec, ...]) -> FollowerConfig:
    return FollowerConfig(
        perception=PerceptionConfig(target_label="target", queries=queries, alpha=0.6,
                                    min_area_px=20),
        # No feedforward: the video's square does not move as the vehicle flies, which
        # reads as a target fleeing at the vehicle's speed; chasing it, the command would
        # run away and turn with timing noise instead of showing the image-to-world signs.
        servo=ServoConfig(kp=1.0, filter_cutoff_hz=5.0, feedforward=False),
    )


class Steps(MissionObserver):
    def __init__(self, stop_after: int | None = None, stop: StopRequest | None = None) -> None:
        self.steps: list[FollowerStep] = []
        self.stop_after, self.stop = stop_after, stop

    def on_step(self, frame: Frame, step: FollowerStep) -> None:
        self.steps.append(step)
        if self.stop is not None and len(self.steps) == self.stop_after:
            self.stop.set("SIGINT")


def _fly(tmp_path: Path, queries: tuple[QuerySpec, ...], duration_s: float = 1.5,
         observer: Steps | None = None, stop: StopRequest | None = None,
         config: FollowerConfig | None = None) -> tuple[KinematicVehicle, dict]:
    vehicle = KinematicVehicle(climb_gain=4.0, land_speed_mps=4.0).start_realtime()
    try:
        with LatestFrameReader(_video(tmp_path / "v.avi"), K, timestamps="stream",
                               realtime=True, frame_timeout_s=3.0) as reader:
            report = fly_live(vehicle, reader, config or _config(queries),
                              live_options(1.0, duration_s), observers=[observer or Steps()],
                              stop=stop)
    finally:
        vehicle.close()
    return vehicle, report.__dict__


QUERIES = (QuerySpec(label="target", kind="click", pixel=SQUARE),
           QuerySpec(label="ground", kind="click", pixel=(20.0, 100.0)))


def test_live_mission_takes_off_follows_and_lands(tmp_path: Path) -> None:
    steps = Steps()
    vehicle, report = _fly(tmp_path, QUERIES, observer=steps)
    assert vehicle.mode is FlightMode.LANDED and report["completed"]
    assert report["frames"] >= 10 and report["tracked_frames"] >= 0.8 * report["frames"]
    # The square sits right of (body -y) and above (body +x) the image centre, with the
    # vehicle's yaw 0 (east): commands go east (+x) and south (-y).
    follows = [s for s in steps.steps if s.command is not None and s.error is not None]
    vx, vy = np.mean([s.command.velocity[:2] for s in follows], axis=0)
    assert vx > 0.05 and vy < -0.05


def test_ctrl_c_on_a_live_vehicle_stops_following_and_lands(tmp_path: Path) -> None:
    stop = StopRequest()
    vehicle, report = _fly(tmp_path, QUERIES, duration_s=30.0, observer=Steps(5, stop),
                           stop=stop)
    assert report["stopped"] == "SIGINT" and not report["completed"]
    assert report["frames"] == 5
    assert vehicle.mode is FlightMode.LANDED


def test_live_refuses_simulated_click_before_take_off(tmp_path: Path) -> None:
    queries = (QuerySpec(label="target", kind="click", on="car"),)
    vehicle = KinematicVehicle()
    with pytest.raises(PreflightError, match="simulated object 'car'"), \
            LatestFrameReader(_video(tmp_path / "v.avi", 10), K, timestamps="stream") as reader:
        fly_live(vehicle, reader, _config(queries), live_options(1.0, 1.0))
    assert vehicle.mode is FlightMode.DISARMED and not vehicle.commands


def test_bad_checkpoint_fails_before_take_off(tmp_path: Path) -> None:
    from fan_core.perception.errors import BackendError

    queries = (QuerySpec(label="target", kind="click", pixel=SQUARE),)
    config = FollowerConfig(perception=PerceptionConfig(
        target_label="target", queries=queries, descriptor="dino",
        checkpoint=tmp_path / "missing"))
    vehicle = KinematicVehicle()
    with pytest.raises(BackendError, match="missing"), \
            LatestFrameReader(_video(tmp_path / "v.avi", 10), K, timestamps="stream") as reader:
        fly_live(vehicle, reader, config, live_options(1.0, 1.0))
    assert vehicle.mode is FlightMode.DISARMED and not vehicle.commands


def test_a_camera_of_another_size_is_refused_before_take_off(tmp_path: Path) -> None:
    from fan_core.io.video import VideoSourceError

    vehicle = KinematicVehicle()
    other = CameraIntrinsics.from_fovy(60.0, 320, 240)
    with pytest.raises(VideoSourceError, match="160x120 frames but the intrinsics are for "
                                               "320x240"), \
            LatestFrameReader(_video(tmp_path / "v.avi", 10), other) as reader:
        fly_live(vehicle, reader, _config(QUERIES), live_options(1.0, 1.0))
    assert vehicle.mode is FlightMode.DISARMED
