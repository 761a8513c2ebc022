"""Closed-loop metrics, computed from ground truth the simulator knows and fan_core doesn't.

Definitions (the summary.json keys):
- following_error_mean_m: the paper's metric. For each follower xy sample, the distance
  to the closest point of the target's xy trajectory (the polyline through all target
  samples of the run); the mean over follower samples.
- tracking_error_mean_m / _p95_m: time-aligned xy distance follower-target.
- target_in_view_fraction: among frames where the target is not occluded, the fraction
  in which at least one of its pixels is in the image.
- detection_tp / detection_fp: frames in which a target was reported and at least /
  less than half of the reported mask's pixels lie on the true target. An fp is the
  tracker following something else (the tunnel, the ground, a distractor).
- mask_iou_mean: mean IoU of reported and true masks over the tp frames.
- occlusions: each interval the target is hidden (ground truth), with the time from its
  end to the first tp frame (null when it was never reacquired).
All samples count from the first frame the follower is airborne at altitude.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from fan_core.types import BoolArray, FloatArray, Pose

if TYPE_CHECKING:
    from fan_core.follower import FollowerStep
    from fan_sim.world import SimFrame

ON_TARGET_FRACTION = 0.5


@dataclass
class Occlusion:
    start_s: float
    end_s: float | None = None
    reacquired_after_s: float | None = None

    def as_dict(self) -> dict[str, float | None]:
        return {"start_s": self.start_s, "end_s": self.end_s,
                "reacquired_after_s": self.reacquired_after_s}


@dataclass
class FrameScore:
    """Per-frame detection outcome against ground truth."""

    reported: bool
    true_positive: bool
    iou: float


def score_frame(predicted: BoolArray | None, truth: BoolArray) -> FrameScore:
    if predicted is None or not predicted.any():
        return FrameScore(False, False, 0.0)
    on_target = np.logical_and(predicted, truth).sum()
    reported_area = predicted.sum()
    union = reported_area + truth.sum() - on_target
    iou = float(on_target / union) if union else 0.0
    return FrameScore(True, bool(on_target >= ON_TARGET_FRACTION * reported_area), iou)


@dataclass
class MetricsRecorder:
    """Accumulates one sample per processed frame; `summary()` gives the metrics."""

    times: list[float] = field(default_factory=list)
    follower_xy: list[FloatArray] = field(default_factory=list)
    target_xy: list[FloatArray] = field(default_factory=list)
    visible: list[bool] = field(default_factory=list)
    occluded: list[bool] = field(default_factory=list)
    scores: list[FrameScore] = field(default_factory=list)
    occlusions: list[Occlusion] = field(default_factory=list)
    target_name: str | None = None

    def on_frame(self, sim: SimFrame, step: FollowerStep, vehicle_pose: Pose) -> None:
        """fan_sim.observers.SimObserver: one sample against the followed target's truth."""
        if self.target_name is None:
            raise ValueError("MetricsRecorder.on_frame needs target_name")
        truth = sim.truth_of(self.target_name)
        target = step.perception.target if step.perception is not None else None
        predicted = target.masks[0] if target is not None and len(target) else None
        self.add(sim.frame.timestamp, vehicle_pose.position, truth.pose.position,
                 sim.mask(self.target_name), truth.occluded, predicted)

    def add(self, t: float, follower_pos: FloatArray, target_pos: FloatArray,
            truth_mask: BoolArray, occluded: bool, predicted: BoolArray | None) -> FrameScore:
        score = score_frame(predicted, truth_mask)
        self.times.append(t)
        self.follower_xy.append(np.asarray(follower_pos[:2], dtype=float))
        self.target_xy.append(np.asarray(target_pos[:2], dtype=float))
        self.visible.append(bool(truth_mask.any()))
        self.occluded.append(occluded)
        self.scores.append(score)
        self._track_occlusion(t, occluded, score)
        return score

    def _track_occlusion(self, t: float, occluded: bool, score: FrameScore) -> None:
        last = self.occlusions[-1] if self.occlusions else None
        if occluded:
            if last is None or last.end_s is not None:
                self.occlusions.append(Occlusion(start_s=t))
            return
        if last is None:
            return
        if last.end_s is None:
            last.end_s = t
        if last.reacquired_after_s is None and score.true_positive:
            last.reacquired_after_s = t - last.end_s

    def summary(self) -> dict[str, Any]:
        if not self.times:
            raise ValueError("MetricsRecorder.summary: no samples were recorded")
        f, g = np.array(self.follower_xy), np.array(self.target_xy)
        tracking = np.linalg.norm(f - g, axis=1)
        not_occluded = ~np.array(self.occluded)
        visible = np.array(self.visible)
        tp = [s for s in self.scores if s.true_positive]
        return {
            "following_error_mean_m": float(distance_to_polyline(f, g).mean()),
            "tracking_error_mean_m": float(tracking.mean()),
            "tracking_error_p95_m": float(np.percentile(tracking, 95)),
            "target_in_view_fraction": float(visible[not_occluded].mean())
            if not_occluded.any() else 0.0,
            "detection_tp": len(tp),
            "detection_fp": sum(1 for s in self.scores if s.reported and not s.true_positive),
            "mask_iou_mean": float(np.mean([s.iou for s in tp])) if tp else 0.0,
            "occlusions": [o.as_dict() for o in self.occlusions],
            "frames": len(self.times),
        }


def distance_to_polyline(points: FloatArray, polyline: FloatArray, chunk: int = 256
                         ) -> FloatArray:
    """Distance of each (N, 2) point to the closest point of an (M, 2) polyline."""
    if len(polyline) == 1:
        return np.linalg.norm(points - polyline[0], axis=1)
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    ab2 = np.maximum((ab * ab).sum(axis=1), 1e-12)
    out = np.empty(len(points))
    for start in range(0, len(points), chunk):
        p = points[start:start + chunk, None, :]  # (n, 1, 2)
        t = np.clip(((p - a) * ab).sum(axis=2) / ab2, 0.0, 1.0)
        closest = a + t[..., None] * ab
        out[start:start + chunk] = np.linalg.norm(p - closest, axis=2).min(axis=1)
    return out
