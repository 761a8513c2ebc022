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

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import rerun as rr

from fan_core.types import BoolArray, CameraIntrinsics, Detections, FloatArray, Frame

PREDICTED_CLASS = 1
GROUND_TRUTH_CLASS = 2


class Recorder:
    """Writes one run to an .rrd file.

    Per-frame numbers (positions, camera poses, scalars) are buffered and written as
    columns at `close()`: one rerun call per series instead of one per frame, which
    keeps the recorder off the closed loop's critical path. Images and masks are
    logged as they come, every `image_every` frames.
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
        rec = self._rec
        rec.log("world/camera/image", rr.Image(frame.image).compress(self.jpeg_quality))
        if target is not None and len(target):
            rec.log("world/camera/image/predicted",
                    rr.SegmentationImage(target.masks[0].view(np.uint8) * PREDICTED_CLASS))
            rec.log("world/camera/image/box",
                    rr.Boxes2D(array=target.boxes[:1], array_format=rr.Box2DFormat.XYXY,
                               labels=[f"{target.scores[0]:.2f}"]))
        else:
            rec.log("world/camera/image/predicted", rr.Clear(recursive=False))
            rec.log("world/camera/image/box", rr.Clear(recursive=False))
        if ground_truth_mask is not None:
            rec.log("world/camera/image/ground_truth",
                    rr.SegmentationImage(ground_truth_mask.view(np.uint8) * GROUND_TRUTH_CLASS))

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
            t, p, q = zip(*self._camera, strict=True)
            xyzw = np.array(q)[:, [1, 2, 3, 0]]
            rec.send_columns("world/camera", indexes=[rr.TimeColumn("sim_time", duration=t)],
                             columns=rr.Transform3D.columns(translation=np.array(p),
                                                            quaternion=xyzw))
        for key, (t, v) in self._scalars.items():
            rec.send_columns(f"series/{key}", indexes=[rr.TimeColumn("sim_time", duration=t)],
                             columns=rr.Scalars.columns(scalars=v))

    def close(self) -> None:
        """Write the buffered series and trajectories and flush the file."""
        if self._times:
            self._flush_columns()
        self._rec.flush()
        self._rec.disconnect()
