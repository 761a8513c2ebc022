"""A latest-frame video reader for live sources (cameras, RTSP/UDP streams, files).

OpenCV's VideoCapture queues frames; a consumer slower than the camera then works on
ever older images and the follower reacts to where the target was seconds ago. This
reader grabs on its own thread and keeps a buffer of one: read() always returns the
newest frame, and the frames it skipped are counted in `dropped`.

It is also the mission's frame source on hardware (fan_core.mission.FrameSource):
`reference_frame()` and `next_frame(until)` wait at most `frame_timeout_s` for a frame
and raise VideoSourceError when none comes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Literal, Protocol

import cv2
import numpy as np

from fan_core.types import CameraIntrinsics, Frame

Source = int | str | Path


class VideoSourceError(RuntimeError):
    """The video source cannot be opened or delivers frames that do not fit."""


class Capture(Protocol):
    """What the reader's thread uses of a source (the part of cv2.VideoCapture it calls):
    `grab()` waits for the next frame (False: the source ended), `retrieve()` gives it as
    BGR, `get(cv2.CAP_PROP_POS_MSEC)` its position in the source."""

    def grab(self) -> bool: ...

    def retrieve(self) -> tuple[bool, np.ndarray | None]: ...

    def get(self, prop: int) -> float: ...

    def release(self) -> None: ...


class LatestFrameReader:
    """Threaded VideoCapture reader with a buffer of one.

    source: a camera index, a device path, a stream URL or a video file.
    intrinsics: the camera's; frames of another size are an error (calibrate that size).
    timestamps: "clock" stamps each frame with clock() right after it is grabbed (live
      sources); "stream" uses the container's position (CAP_PROP_POS_MSEC), for files.
    realtime: pace a file at its own frame rate, as a live camera would deliver it.
    clock: the time base of "clock" timestamps and of `next_frame(until)`.
    frame_timeout_s: how long `reference_frame` / `next_frame` wait for a frame.
    """

    def __init__(
        self,
        source: Source,
        intrinsics: CameraIntrinsics,
        *,
        timestamps: Literal["clock", "stream"] = "clock",
        realtime: bool = False,
        clock: Callable[[], float] = time.monotonic,
        api_preference: int = cv2.CAP_ANY,
        frame_timeout_s: float = 2.0,
    ) -> None:
        if isinstance(source, Path):
            source = str(source)
        # "0" on a command line means camera 0, not a file named "0".
        self.source: int | str = int(source) if isinstance(source, str) and source.isdigit() \
            else source
        self.intrinsics = intrinsics
        self.timestamps = timestamps
        self.realtime = realtime
        self.clock = clock
        self.api_preference = api_preference
        self.frame_timeout_s = frame_timeout_s
        self._cap: Capture | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._returned_index = -1
        self._grabbed = 0
        self._dropped = 0
        self._finished = False
        self._error: Exception | None = None

    # -- lifecycle ---------------------------------------------------------------------

    def start(self) -> LatestFrameReader:
        if self._thread is not None:
            raise RuntimeError("LatestFrameReader.start: already started")
        self._cap = self._open_capture()
        self._thread = threading.Thread(target=self._run, name="LatestFrameReader",
                                        daemon=True)
        self._thread.start()
        return self

    def _open_capture(self) -> Capture:
        """The grabbing backend (OpenCV's VideoCapture here; an RTP stream reader
        overrides this, see fan_core.io.stream)."""
        if isinstance(self.source, str) and "://" not in self.source \
                and not Path(self.source).exists():
            raise VideoSourceError(f"video source {self.source!r} does not exist; give a "
                                   "camera index, a device path, a stream URL or a file")
        cap = cv2.VideoCapture(self.source, self.api_preference)
        if not cap.isOpened():
            cap.release()
            raise VideoSourceError(
                f"video source {self.source!r} could not be opened by OpenCV; check the "
                "device / URL / file and the OpenCV build's backends (cv2.getBuildInformation)")
        return cap

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread and release the source (idempotent)."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def __enter__(self) -> LatestFrameReader:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def finished(self) -> bool:
        """The source ended (end of file, camera unplugged) or the reader was stopped."""
        return self._finished

    @property
    def dropped(self) -> int:
        """Frames grabbed but overwritten before anyone read them."""
        return self._dropped

    @property
    def grabbed(self) -> int:
        return self._grabbed

    # -- consumer side ---------------------------------------------------------------

    def read(self, timeout_s: float | None = 1.0) -> Frame | None:
        """The newest frame not returned before; waits up to timeout_s for one.

        None when none arrives in time or the source has ended with nothing new.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cond:
            while True:
                if self._error is not None:
                    raise self._error
                if self._latest is not None and self._latest.index > self._returned_index:
                    self._returned_index = self._latest.index
                    return self._latest
                if self._finished or self._stop.is_set():
                    return None
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def reference_frame(self) -> Frame:
        """FrameSource: the newest frame (the queries are given on it)."""
        return self._wait_frame()

    def next_frame(self, until: float) -> Frame | None:
        """FrameSource: the newest frame, or None once `clock()` has reached `until`."""
        if self.clock() >= until:
            return None
        return self._wait_frame()

    def result_ready(self, frame: Frame) -> None:
        """FrameSource: nothing to do, time went on while perception ran."""

    def _wait_frame(self) -> Frame:
        frame = self.read(timeout_s=self.frame_timeout_s)
        if frame is not None:
            return frame
        if self.finished and not self._stop.is_set():
            raise VideoSourceError(f"video source {self.source!r} ended (end of the file, or "
                                   f"the camera went away)")
        raise VideoSourceError(f"no camera frame from {self.source!r} within "
                               f"{self.frame_timeout_s} s; check the stream URL / device and "
                               f"that it is streaming")

    def latest(self) -> Frame | None:
        """The newest frame without waiting (may be one already returned)."""
        with self._cond:
            if self._error is not None:
                raise self._error
            return self._latest

    # -- grabbing thread -------------------------------------------------------------

    def _run(self) -> None:
        assert self._cap is not None
        cap = self._cap
        t_start = self.clock()
        try:
            while not self._stop.is_set():
                if not cap.grab():
                    break
                stamp = self.clock()
                pos_s = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                ok, bgr = cap.retrieve()
                if not ok or bgr is None:
                    break
                if self.realtime:
                    wait = t_start + pos_s - self.clock()
                    if wait > 0 and self._stop.wait(wait):
                        break
                frame = self._to_frame(bgr, pos_s if self.timestamps == "stream" else stamp)
                with self._cond:
                    if self._latest is not None and self._latest.index > self._returned_index:
                        self._dropped += 1
                    self._latest = frame
                    self._grabbed += 1
                    self._cond.notify_all()
        except Exception as exc:  # surfaced to the consumer by read() / latest()
            with self._cond:
                self._error = exc
        finally:
            cap.release()
            with self._cond:
                self._finished = True
                self._cond.notify_all()

    def _to_frame(self, bgr: np.ndarray, timestamp: float) -> Frame:
        h, w = bgr.shape[:2]
        k = self.intrinsics
        if (w, h) != (k.width, k.height):
            raise VideoSourceError(
                f"video source {self.source!r} delivers {w}x{h} frames but the intrinsics are "
                f"for {k.width}x{k.height}; calibrate for this size or set the capture size")
        rgb = np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)
        return Frame(image=rgb, timestamp=float(timestamp), intrinsics=k, index=self._grabbed)
