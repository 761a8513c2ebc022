"""The latest-frame reader, on video files written by cv2.VideoWriter in the test."""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from fan_core.io.video import LatestFrameReader, VideoSourceError
from fan_core.types import CameraIntrinsics

W, H, FPS = 64, 48, 30.0
K = CameraIntrinsics.from_fovy(60.0, W, H)


def _video(path: Path, frames: int) -> Path:
    """Frame i is uniform grey 5 * i (in BGR), so its index can be read back."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (W, H))
    assert writer.isOpened(), "this OpenCV build cannot write MJPG"
    for i in range(frames):
        writer.write(np.full((H, W, 3), 5 * i, np.uint8))
    writer.release()
    return path


def _index(image: np.ndarray) -> int:
    return int(round(float(image.mean()) / 5.0))


def test_a_late_reader_gets_the_newest_frame(tmp_path: Path) -> None:
    src = _video(tmp_path / "v.avi", 40)
    with LatestFrameReader(src, K, timestamps="stream") as reader:
        deadline = time.monotonic() + 10.0
        while not reader.finished and time.monotonic() < deadline:
            time.sleep(0.01)
        frame = reader.read(timeout_s=1.0)
        assert frame is not None
        assert frame.index == 39 and _index(frame.image) == 39
        assert frame.image.shape == (H, W, 3) and frame.intrinsics == K
        assert frame.timestamp == pytest.approx(39 / FPS, abs=1e-3)
        assert reader.grabbed == 40 and reader.dropped == 39
        assert reader.read(timeout_s=0.1) is None  # ended, nothing newer
        assert reader.latest() is frame


def test_a_slow_consumer_skips_to_the_latest(tmp_path: Path) -> None:
    src = _video(tmp_path / "v.avi", 30)  # one second of video, paced like a camera
    got = []
    with LatestFrameReader(src, K, timestamps="stream", realtime=True) as reader:
        while (frame := reader.read(timeout_s=2.0)) is not None:
            got.append(frame)
            time.sleep(0.1)  # a 10 Hz consumer
    indices = [f.index for f in got]
    assert len(got) <= 13 and indices[-1] >= 25
    assert all(b > a for a, b in itertools.pairwise(indices))  # never the same frame twice
    assert max(b - a for a, b in itertools.pairwise(indices)) >= 2  # old frames dropped
    assert all(_index(f.image) == f.index for f in got)
    assert all(f.timestamp == pytest.approx(f.index / FPS, abs=1e-3) for f in got)
    assert reader.dropped == reader.grabbed - len(got)


def test_clock_timestamps(tmp_path: Path) -> None:
    src = _video(tmp_path / "v.avi", 5)
    ticks = itertools.count(100.0, 0.5)
    with LatestFrameReader(src, K, clock=lambda: next(ticks)) as reader:
        frame = reader.read(timeout_s=2.0)
    assert frame is not None and frame.timestamp >= 100.0


def test_stop_is_clean_and_prompt(tmp_path: Path) -> None:
    src = _video(tmp_path / "v.avi", 50)  # 1.7 s, paced
    reader = LatestFrameReader(src, K, realtime=True).start()
    assert reader.read(timeout_s=2.0) is not None
    t0 = time.monotonic()
    reader.stop()
    assert time.monotonic() - t0 < 1.0
    assert not reader.running and reader.finished
    assert reader.read(timeout_s=0.1) is None
    reader.stop()  # idempotent


def test_errors(tmp_path: Path) -> None:
    with pytest.raises(VideoSourceError, match="does not exist"):
        LatestFrameReader(tmp_path / "missing.avi", K).start()
    (tmp_path / "junk.avi").write_bytes(b"not a video")
    with pytest.raises(VideoSourceError, match="could not be opened"):
        LatestFrameReader(tmp_path / "junk.avi", K).start()
    src = _video(tmp_path / "v.avi", 3)
    wrong = CameraIntrinsics.from_fovy(60.0, 320, 240)
    with LatestFrameReader(src, wrong) as reader, pytest.raises(VideoSourceError,
                                                                  match="64x48"):
        reader.read(timeout_s=2.0)
    reader = LatestFrameReader(src, K).start()
    with pytest.raises(RuntimeError, match="already started"):
        reader.start()
    reader.stop()
