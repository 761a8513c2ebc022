"""The rerun recording holds what the README promises, and reads back without error."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from fan_core.types import CameraIntrinsics, Detections, Frame, Pose
from fan_sim.recording import Recorder

K = CameraIntrinsics.from_fovy(60.0, 64, 48)


def _rerun(*args: str) -> str:
    out = subprocess.run([sys.executable, "-m", "rerun", "rrd", *args], check=True,
                         capture_output=True, text=True, timeout=60)
    return out.stdout + out.stderr


def test_recording_has_trajectories_frames_masks_and_series(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    rec = Recorder(path, "test", image_every=2)
    rec.log_intrinsics(K)
    mask = np.zeros((1, 48, 64), bool)
    mask[0, 10:20, 10:30] = True
    target = Detections.from_masks(mask, np.array([0.9]), np.array([0]), ("car",))
    image = np.zeros((48, 64, 3), np.uint8)
    for k in range(10):
        frame = Frame(image, k / 30, K, Pose(np.array([0.0, 0.0, 4.0]),
                                             np.array([0.0, 1.0, 0.0, 0.0])), k)
        rec.log_step(frame, np.array([0.1 * k, 0.0, 4.0]), {"car": np.array([0.1 * k, 0, 0])},
                     "follow" if k < 5 else "lost", {"tracking_error_m": 0.5},
                     target if k < 5 else None, mask[0])
    rec.close()
    assert "verified without error" in _rerun("verify", str(path))
    entities = set(re.findall(r"/(?:world|series|log)[\w/]*", _rerun("print", str(path))))
    for name in ("/world/follower", "/world/target/car", "/world/trajectories/follower",
                 "/world/camera", "/world/camera/image", "/world/camera/image/predicted",
                 "/world/camera/image/ground_truth", "/world/camera/image/box",
                 "/series/tracking_error_m", "/log/state"):
        assert name in entities, (name, sorted(entities))


def test_closing_twice_changes_nothing(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    rec = Recorder(path, "test")
    rec.log_step(Frame(np.zeros((48, 64, 3), np.uint8), 0.0, K), np.zeros(3), {}, "follow", {})
    rec.close()
    size = path.stat().st_size
    rec.close()  # the runner's clean-up may reach it twice (an error, then a stop)
    assert size > 0 and path.stat().st_size == size
