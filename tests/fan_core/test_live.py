"""Live following: a video source, a wall-clock vehicle, the whole take-off/follow/land."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from fan_core.config import FollowerConfig, PerceptionConfig, QuerySpec, ServoConfig
from fan_core.follower import FollowerState
from fan_core.io.video import LatestFrameReader
from fan_core.live import LiveFollower, LiveOptions, LiveRunError
from fan_core.types import CameraIntrinsics, FlightMode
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
        servo=ServoConfig(kp=1.0, filter_cutoff_hz=5.0),
    )


def test_live_follower_takes_off_follows_and_lands(tmp_path: Path) -> None:
    queries = (QuerySpec(label="target", kind="click", pixel=SQUARE),
               QuerySpec(label="ground", kind="click", pixel=(20.0, 100.0)))
    vehicle = KinematicVehicle(climb_gain=4.0, land_speed_mps=4.0).start_realtime()
    steps = []
    with LatestFrameReader(_video(tmp_path / "v.avi"), K, timestamps="stream",
                           realtime=True) as reader:
        live = LiveFollower(vehicle, reader, _config(queries),
                            LiveOptions(altitude_m=1.0, duration_s=1.5, frame_timeout_s=3.0))
        summary = live.run(lambda frame, step: steps.append(step))
    vehicle.close()
    assert live.follower.state is FollowerState.DONE
    assert summary["frames"] >= 10 and summary["tracked_fraction"] >= 0.8
    # The square sits right of (body -y) and above (body +x) the image centre, with the
    # vehicle's yaw 0 (east): commands go east (+x) and south (-y).
    follows = [s for s in steps if s.state is FollowerState.FOLLOW]
    vx, vy = np.mean([s.command.velocity[:2] for s in follows], axis=0)
    assert vx > 0.05 and vy < -0.05


def test_live_refuses_simulated_click(tmp_path: Path) -> None:
    queries = (QuerySpec(label="target", kind="click", on="car"),)
    with pytest.raises(LiveRunError, match="simulated object 'car'"):
        LiveFollower(KinematicVehicle(), None, _config(queries),  # type: ignore[arg-type]
                     LiveOptions(altitude_m=1.0, duration_s=1.0))


def test_bad_checkpoint_fails_before_take_off(tmp_path: Path) -> None:
    from fan_core.perception.errors import BackendError

    queries = (QuerySpec(label="target", kind="click", pixel=SQUARE),)
    config = FollowerConfig(perception=PerceptionConfig(
        target_label="target", queries=queries, descriptor="dino",
        checkpoint=tmp_path / "missing"))
    vehicle = KinematicVehicle()
    live = LiveFollower(vehicle, None, config,  # type: ignore[arg-type]
                        LiveOptions(altitude_m=1.0, duration_s=1.0))
    with pytest.raises(BackendError, match="missing"):
        live.run()
    assert vehicle.mode is FlightMode.DISARMED and not vehicle.commands
