"""Rerun recording of a closed-loop run: trajectories, camera frames, masks, time series.

Entity layout (open the .rrd with `rerun FILE`):
  world/follower, world/target/<name>      current positions (Points3D) on timeline sim_time
  world/trajectories/*                     full paths (LineStrips3D), written at the end
  world/camera                             camera pose (Transform3D) + Pinhole
  world/camera/image                       RGB frame (JPEG-compressed to keep files small)
  world/camera/image/predicted             predicted target mask (SegmentationImage, class 1)
  world/camera/image/ground_truth          ground-truth target mask (class 2)
  world/camera/image/box                   predicted target box (Boxes2D)
  series/*                                 scalars: errors, commands, confidence, state
  log/state                                follower state changes (TextLog)
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np
import rerun as rr

from fan_core.types import BoolArray, CameraIntrinsics, Detections, FloatArray, Frame

PREDICTED_CLASS = 1
GROUND_TRUTH_CLASS = 2


class Recorder:
    """Writes one run to an .rrd file.

    Per-frame numbers (positions, camera poses, scalars) are buffered and written as
    columns at `close()`: one rerun call per series instead of one per frame. Images and
    masks, every `image_every` frames, go to a writer thread that JPEG-encodes and logs
    them (OpenCV's encoder releases the GIL), so they cost the loop little more than a
    queue put. Both keep the recorder off the closed loop's critical path.
    """

    def __init__(self, path: Path, run_name: str, image_every: int = 1,
                 jpeg_quality: int = 75) -> None:
        if image_every < 1:
            raise ValueError(f"Recorder: image_every must be >= 1, got {image_every}")
        self.path = path
        self.image_every = image_every
        self.jpeg_quality = jpeg_quality
        self._rec = rr.RecordingStream("fan", recording_id=run_name)
        self._rec.save(str(path))
        self._last_state: str | None = None
        self._times: list[float] = []
        self._positions: dict[str, list[FloatArray]] = {}
        self._camera: list[tuple[float, FloatArray, FloatArray]] = []
        self._scalars: dict[str, tuple[list[float], list[float]]] = {}
        self._log_static()
        self._closed = False
        self._queue: queue.Queue[tuple | None] = queue.Queue(maxsize=32)
        self._writer = threading.Thread(target=self._write_images, name="rerun-images",
                                        daemon=True)
        self._writer.start()

    def _log_static(self) -> None:
        rec = self._rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(
            "world/camera/image",
            rr.AnnotationContext([
                rr.AnnotationInfo(id=PREDICTED_CLASS, label="predicted", color=(255, 64, 0)),
                rr.AnnotationInfo(id=GROUND_TRUTH_CLASS, label="ground truth",
                                  color=(0, 200, 255)),
            ]),
            static=True,
        )

    def log_intrinsics(self, intrinsics: CameraIntrinsics) -> None:
        self._rec.log(
            "world/camera/image",
            rr.Pinhole(image_from_camera=intrinsics.matrix(),
                       resolution=[intrinsics.width, intrinsics.height],
                       camera_xyz=rr.ViewCoordinates.RDF),
            static=True,
        )

    def log_step(
        self,
        frame: Frame,
        follower_position: FloatArray,
        target_positions: Mapping[str, FloatArray],
        state: str,
        scalars: Mapping[str, float],
        target: Detections | None = None,
        ground_truth_mask: BoolArray | None = None,
    ) -> None:
        t = frame.timestamp
        self._times.append(t)
        self._positions.setdefault("follower", []).append(np.array(follower_position, float))
        for name, pos in target_positions.items():
            self._positions.setdefault(f"target/{name}", []).append(np.array(pos, float))
        if frame.camera_pose is not None:
            self._camera.append((t, frame.camera_pose.position, frame.camera_pose.quaternion))
        for key, value in scalars.items():
            if np.isfinite(value):
                times, values = self._scalars.setdefault(key, ([], []))
                times.append(t)
                values.append(float(value))
        if state != self._last_state or frame.index % self.image_every == 0:
            self._rec.set_time("sim_time", duration=t)
        if state != self._last_state:
            self._rec.log("log/state", rr.TextLog(f"follower state: {state}"))
            self._last_state = state
        if frame.index % self.image_every == 0:
            self._images(frame, target, ground_truth_mask)

    def _images(self, frame: Frame, target: Detections | None,
                ground_truth_mask: BoolArray | None) -> None:
        predicted = None
        if target is not None and len(target):
            predicted = (target.masks[0], target.boxes[:1].copy(), float(target.scores[0]))
        self._queue.put((frame.timestamp, frame.image, predicted, ground_truth_mask))

    def _write_images(self) -> None:
        rec = self._rec
        params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
        while (item := self._queue.get()) is not None:
            t, image, predicted, truth = item
            rec.set_time("sim_time", duration=t)  # the time context is per thread
            ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), params)
            if ok:
                rec.log("world/camera/image",
                        rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg"))
            if predicted is not None:
                mask, box, score = predicted
                rec.log("world/camera/image/predicted",
                        rr.SegmentationImage(mask.view(np.uint8) * PREDICTED_CLASS))
                rec.log("world/camera/image/box",
                        rr.Boxes2D(array=box, array_format=rr.Box2DFormat.XYXY,
                                   labels=[f"{score:.2f}"]))
            else:
                rec.log("world/camera/image/predicted", rr.Clear(recursive=False))
                rec.log("world/camera/image/box", rr.Clear(recursive=False))
            if truth is not None:
                rec.log("world/camera/image/ground_truth",
                        rr.SegmentationImage(truth.view(np.uint8) * GROUND_TRUTH_CLASS))

    def _flush_columns(self) -> None:
        rec = self._rec
        times = rr.TimeColumn("sim_time", duration=self._times)
        colors = {"follower": (255, 200, 0)}
        for name, points in self._positions.items():
            pos = np.array(points)
            color = colors.get(name, (220, 40, 40))
            rec.send_columns(f"world/{name}", indexes=[times],
                             columns=rr.Points3D.columns(positions=pos).partition([1] * len(pos)))
            rec.log(f"world/{name}", rr.Points3D.from_fields(colors=[color], radii=[0.08]),
                    static=True)
            if len(pos) > 1:
                rec.log(f"world/trajectories/{name}", rr.LineStrips3D([pos], colors=[color]),
                        static=True)
        if self._camera:
            stamps = [c[0] for c in self._camera]
            p = [c[1] for c in self._camera]
            xyzw = np.array([c[2] for c in self._camera])[:, [1, 2, 3, 0]]
            rec.send_columns("world/camera",
                             indexes=[rr.TimeColumn("sim_time", duration=stamps)],
                             columns=rr.Transform3D.columns(translation=np.array(p),
                                                            quaternion=xyzw))
        for key, (t, v) in self._scalars.items():
            rec.send_columns(f"series/{key}", indexes=[rr.TimeColumn("sim_time", duration=t)],
                             columns=rr.Scalars.columns(scalars=v))

    def close(self) -> None:
        """Write the queued images, the buffered series and trajectories; flush the file
        and finish it (rerun writes the footer that `rerun rrd verify` checks). The run
        ends through here on every path, a stop by a signal included; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._writer.is_alive():
                self._queue.put(None)
                self._writer.join()
            if self._times:
                self._flush_columns()
        finally:
            self._rec.flush()
            self._rec.disconnect()
