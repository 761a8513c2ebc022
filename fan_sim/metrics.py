"""Closed-loop metrics, computed from ground truth the simulator knows and fan_core doesn't.

    metrics = MetricsRecorder("car")
    for each followed frame:
        score = metrics.on_frame(sim_frame, follower_step, world.vehicle_pose())
    summary = metrics.summary()

Every sum is kept as it goes, in memory that does not grow with the run's length: a
3600 s run costs what a 60 s run costs, and `summary()` takes milliseconds. docs/metrics.md
defines every key; in short (times are frames x the mean frame interval):

- following_error_mean_m: the paper's metric. For each follower xy sample, the distance
  to the closest point of the target's xy trajectory (all target samples of the run);
  the mean over follower samples. Both are kept on grids (see `PolylineDistance`):
  within 2.0 cm of the exact value. A follower hovering on the target's track scores
  low here even when it lost the target: read it with the honest metrics below.
- tracking_error_mean_m / _p95_m: time-aligned xy distance follower-target (p95 from a
  log histogram: within 0.5 %).
- visible_time_s: time the target could be seen (not occluded: `TargetTruth.occluded`,
  less than half of it hidden by other objects), in the image or not.
- target_in_view_fraction: over the visible time, the share in which at least one of its
  pixels is in the image.
- tracked_fraction: over the visible time, the share with a true-positive report.
- lost_time_s / lost_longest_s: visible time with no target reported at all (all of it,
  and the longest stretch).
- detection_tp / detection_fp: frames in which a target was reported and at least /
  less than half of the reported mask's pixels lie on the true target.
- false_lock_frames / false_lock_object / false_lock_objects: the fp frames in which at
  least half of the reported mask lies on one other object (a twin, a distractor, a
  tunnel), the object most of them were on, and the count per object.
- mask_iou_mean: mean IoU of reported and true masks over the tp frames.
- predicted_frames / rejected_reports: frames whose command followed the target
  estimator's prediction rather than a measurement (coasting, a missed frame), and the
  target reports the follower refused (motion gate, look-alike memory): FollowerStep's
  `predicted` and `rejected`.
- occlusions: each interval the target is occluded (by anything), with the time from its
  end (visible again) to the first tp frame, null when it was never reacquired;
  occlusion_stats aggregates them (a never-reacquired one counts with the time it was
  visible without being reacquired, a lower bound).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial import cKDTree

from fan_core.types import BoolArray, FloatArray, Pose

if TYPE_CHECKING:
    from fan_core.follower import FollowerStep
    from fan_sim.world import SimFrame

ON_TARGET_FRACTION = 0.5
MAX_LISTED_OCCLUSIONS = 1000  # the summary lists the first ones; occlusion_stats has all


@dataclass(frozen=True)
class FrameScore:
    """One frame's outcome against ground truth."""

    reported: bool  # the follower reported a target mask
    true_positive: bool  # ... and at least half of it lies on the true target
    iou: float  # of the reported and the true mask (0 when none was reported)
    visible: bool = True  # the target could be seen (not occluded)
    false_lock: str | None = None  # the other object most of the reported mask lies on


def score_frame(predicted: BoolArray | None, segmentation: np.ndarray, label: int,
                object_names: tuple[str, ...] = (), visible: bool = True,
                truth_area: int | None = None) -> FrameScore:
    """Score a reported mask against an object-id image (`SimFrame.segmentation`):
    `label` is the target's id, `object_names[id - 1]` names the others; `truth_area`,
    the target's pixel count, when known."""
    if predicted is None or not predicted.any():
        return FrameScore(False, False, 0.0, visible)
    covered = np.bincount(segmentation[predicted].ravel(), minlength=label + 1)
    reported_area = int(covered.sum())
    on_target = int(covered[label])
    if truth_area is None:
        truth_area = int(np.count_nonzero(segmentation == label))
    union = reported_area + truth_area - on_target
    iou = on_target / union if union else 0.0
    if on_target >= ON_TARGET_FRACTION * reported_area:
        return FrameScore(True, True, iou, visible)
    covered[0] = covered[label] = 0  # the ground and the target itself are no lock
    other = int(np.argmax(covered))
    lock = None
    if other > 0 and covered[other] >= ON_TARGET_FRACTION * reported_area:
        lock = object_names[other - 1] if other <= len(object_names) else f"object {other}"
    return FrameScore(True, False, iou, visible, lock)


class LogHistogram:
    """Streaming quantiles of non-negative values in fixed memory: bins whose edges grow
    by `ratio` from `lo` up (values below `lo` share the first bin, above `hi` the last).
    A quantile is its bin's geometric centre: within sqrt(ratio) - 1 of the exact
    order statistic (0.5 % with the default ratio of 1.01), or `lo` below `lo`."""

    def __init__(self, lo: float = 1e-3, hi: float = 1e4, ratio: float = 1.01) -> None:
        self.lo, self.ratio = lo, ratio
        self._log_ratio = math.log(ratio)
        self.counts = np.zeros(int(math.ceil(math.log(hi / lo) / self._log_ratio)) + 2,
                               dtype=np.int64)

    def add(self, x: float) -> None:
        k = 0 if x < self.lo else 1 + int(math.log(x / self.lo) / self._log_ratio)
        self.counts[min(k, len(self.counts) - 1)] += 1

    @property
    def n(self) -> int:
        return int(self.counts.sum())

    def quantile(self, q: float) -> float:
        """The value at quantile q in [0, 1] (the order statistic at rank q * (n - 1))."""
        n = self.n
        if n == 0:
            raise ValueError("LogHistogram.quantile: no values were added")
        rank = int(math.floor(q * (n - 1)))
        k = int(np.searchsorted(np.cumsum(self.counts), rank + 1))
        if k == 0:
            return self.lo
        return self.lo * self.ratio ** (k - 0.5)


class PolylineDistance:
    """Mean distance of streamed points to a streamed polyline (the paper's following
    error), in memory bounded by the area they cover, not by how many there are.

    The polyline's segments are sampled every `line_cell_m` and kept as the set of
    `line_cell_m` grid cells they pass through; the points are kept as counts per
    `point_cell_m` cell. `mean()` measures from each point cell's centre to the nearest
    line cell's centre (a KD tree): each point's distance is off by at most
    point_cell / sqrt(2) + line_cell * (1/2 + 1/sqrt(2)), 2.0 cm with the defaults
    (2 cm and 5 mm cells; errors mostly cancel in the mean).
    """

    def __init__(self, line_cell_m: float = 0.005, point_cell_m: float = 0.02) -> None:
        self.line_cell_m = line_cell_m
        self.point_cell_m = point_cell_m
        # Cells (ix, iy) are kept as one int each, ix * 2^32 + iy: a third of the memory
        # of a tuple.
        self._line_cells: set[int] = set()
        self._points: dict[int, int] = {}
        self._last: tuple[float, float] | None = None

    @property
    def error_bound_m(self) -> float:
        return self.point_cell_m / math.sqrt(2) + self.line_cell_m * (0.5 + 1 / math.sqrt(2))

    def add_vertex(self, x: float, y: float) -> None:
        """Extend the polyline to (x, y)."""
        h = self.line_cell_m
        last = self._last
        self._last = (x, y)
        if last is None:
            self._line_cells.add((math.floor(x / h) << 32) + math.floor(y / h))
            return
        x0, y0 = last
        dx, dy = x - x0, y - y0
        n = max(math.ceil(math.hypot(dx, dy) / h), 1)
        self._line_cells.update((math.floor((x0 + dx * i / n) / h) << 32)
                                + math.floor((y0 + dy * i / n) / h) for i in range(1, n + 1))

    def add_point(self, x: float, y: float) -> None:
        h = self.point_cell_m
        key = (math.floor(x / h) << 32) + math.floor(y / h)
        self._points[key] = self._points.get(key, 0) + 1

    @staticmethod
    def _centres(keys: np.ndarray, cell: float) -> FloatArray:
        ix = (keys + (1 << 31)) >> 32
        iy = keys - (ix << 32)
        return (np.stack([ix, iy], axis=1).astype(float) + 0.5) * cell

    def mean(self) -> float:
        if not self._points or not self._line_cells:
            raise ValueError("PolylineDistance.mean: needs a vertex and a point")
        line = self._centres(np.fromiter(self._line_cells, np.int64, len(self._line_cells)),
                             self.line_cell_m)
        points = self._centres(np.fromiter(self._points, np.int64, len(self._points)),
                               self.point_cell_m)
        counts = np.fromiter(self._points.values(), dtype=float, count=len(self._points))
        dist, _ = cKDTree(line).query(points)
        return float(np.dot(dist, counts) / counts.sum())

    @property
    def size(self) -> int:
        """Cells held (what the memory grows with)."""
        return len(self._line_cells) + len(self._points)


@dataclass
class Occlusion:
    start_s: float
    end_s: float | None = None
    reacquired_after_s: float | None = None
    hidden_by: str | None = None  # the object hiding most of it when it began

    def as_dict(self) -> dict[str, float | str | None]:
        return {"start_s": self.start_s, "end_s": self.end_s,
                "reacquired_after_s": self.reacquired_after_s, "hidden_by": self.hidden_by}


@dataclass
class _OcclusionLog:
    """Occlusion intervals from the target's visibility, and how fast each was
    reacquired; the first MAX_LISTED_OCCLUSIONS are listed, all are aggregated."""

    listed: list[Occlusion] = field(default_factory=list)
    count: int = 0
    reacquired: int = 0
    reacquired_sum_s: float = 0.0
    worst_s: float = 0.0  # max over reacquired and never-reacquired (lower bound) ones
    current: Occlusion | None = None  # open, or closed and waiting for reacquisition

    def update(self, t: float, visible: bool, true_positive: bool, hidden_by: str | None
               ) -> None:
        cur = self.current
        if not visible:
            if cur is not None and cur.end_s is None:
                return  # still hidden
            self._give_up(t)
            cur = Occlusion(start_s=t, hidden_by=hidden_by)
            self.current = cur
            self.count += 1
            if len(self.listed) < MAX_LISTED_OCCLUSIONS:
                self.listed.append(cur)
            return
        if cur is None:
            return
        if cur.end_s is None:
            cur.end_s = t
        if true_positive:
            cur.reacquired_after_s = t - cur.end_s
            self.reacquired += 1
            self.reacquired_sum_s += cur.reacquired_after_s
            self.worst_s = max(self.worst_s, cur.reacquired_after_s)
            self.current = None

    def _give_up(self, t: float) -> None:
        """A new occlusion begins at t before the last one was reacquired: that one's
        time visible without reacquisition (a lower bound of its reacquisition time)
        counts towards the worst."""
        cur = self.current
        if cur is not None and cur.end_s is not None:
            self.worst_s = max(self.worst_s, t - cur.end_s)
        self.current = None

    def stats(self, end_s: float) -> dict[str, Any]:
        """Aggregates; `end_s`: when the run's last frame ended."""
        worst = self.worst_s
        cur = self.current
        if cur is not None and cur.end_s is not None:  # visible again, not reacquired
            worst = max(worst, end_s - cur.end_s)
        return {
            "count": self.count,
            "never_reacquired": self.count - self.reacquired,
            "reacquired_after_s_max": worst if self.count else None,
            "reacquired_after_s_mean": self.reacquired_sum_s / self.reacquired
            if self.reacquired else None,
        }


class MetricsRecorder:
    """Scores one followed target frame by frame (`on_frame`); `summary()` gives the
    metrics. `target_name`: the target the follower follows (`Scenario.target_name`)."""

    def __init__(self, target_name: str) -> None:
        self.target_name = target_name
        self.frames = 0
        self._t_first = self._t_last = 0.0
        self._tracking_sum = 0.0
        self._tracking = LogHistogram()
        self._following = PolylineDistance()
        self._visible = 0
        self._visible_in_view = 0
        self._tp = 0
        self._tp_visible = 0
        self._fp = 0
        self._iou_sum = 0.0
        self._locks: dict[str, int] = {}
        self._lost = 0
        self._lost_run = 0
        self._lost_longest = 0
        self._predicted = 0
        self._rejected = 0
        self._occlusions = _OcclusionLog()

    def on_frame(self, sim: SimFrame, step: FollowerStep, vehicle_pose: Pose) -> FrameScore:
        """Score one followed frame: `sim` is what the world rendered (with
        segmentation), `step` what the follower did with it, `vehicle_pose` the
        vehicle's true pose at the frame."""
        if sim.segmentation is None:
            raise ValueError("MetricsRecorder.on_frame needs a frame rendered with "
                             "segmentation (World.advance_frame(segmentation=True))")
        truth = sim.truth_of(self.target_name)
        target = step.perception.target if step.perception is not None else None
        predicted = target.masks[0] if target is not None and len(target) else None
        visible = not truth.occluded
        score = score_frame(predicted, sim.segmentation, truth.label, sim.object_names,
                            visible, truth.pixel_count)
        t = sim.frame.timestamp
        if not self.frames:
            self._t_first = t
        self._t_last = t
        self.frames += 1

        fx, fy = float(vehicle_pose.position[0]), float(vehicle_pose.position[1])
        tx, ty = float(truth.pose.position[0]), float(truth.pose.position[1])
        err = math.hypot(fx - tx, fy - ty)
        self._tracking_sum += err
        self._tracking.add(err)
        self._following.add_vertex(tx, ty)
        self._following.add_point(fx, fy)

        if score.true_positive:
            self._tp += 1
            self._iou_sum += score.iou
        elif score.reported:
            self._fp += 1
            if score.false_lock is not None:
                self._locks[score.false_lock] = self._locks.get(score.false_lock, 0) + 1
        lost = visible and not score.reported
        if visible:
            self._visible += 1
            self._visible_in_view += (truth.pixel_count or 0) > 0
            self._tp_visible += score.true_positive
            self._lost += lost
        self._predicted += step.predicted
        self._rejected += step.rejected
        self._lost_run = self._lost_run + 1 if lost else 0
        self._lost_longest = max(self._lost_longest, self._lost_run)
        self._occlusions.update(t, visible, score.true_positive, truth.hidden_by)
        return score

    @property
    def frame_interval_s(self) -> float:
        """Mean time between frames (what one frame counts for in the times)."""
        return (self._t_last - self._t_first) / (self.frames - 1) if self.frames > 1 else 0.0

    def summary(self) -> dict[str, Any]:
        if not self.frames:
            raise ValueError("MetricsRecorder.summary: no frames were recorded")
        dt = self.frame_interval_s
        visible = self._visible
        lock_object = max(self._locks, key=lambda k: self._locks[k]) if self._locks else None
        return {
            "following_error_mean_m": self._following.mean(),
            "tracking_error_mean_m": self._tracking_sum / self.frames,
            "tracking_error_p95_m": self._tracking.quantile(0.95),
            "target_in_view_fraction": self._visible_in_view / visible if visible else 0.0,
            "tracked_fraction": self._tp_visible / visible if visible else 0.0,
            "visible_time_s": visible * dt,
            "lost_time_s": self._lost * dt,
            "lost_longest_s": self._lost_longest * dt,
            "detection_tp": self._tp,
            "detection_fp": self._fp,
            "false_lock_frames": sum(self._locks.values()),
            "false_lock_object": lock_object,
            "false_lock_objects": dict(self._locks),
            "mask_iou_mean": self._iou_sum / self._tp if self._tp else 0.0,
            "predicted_frames": self._predicted,
            "rejected_reports": self._rejected,
            "occlusions": [o.as_dict() for o in self._occlusions.listed],
            "occlusion_stats": self._occlusions.stats(self._t_last + dt),
            "frames": self.frames,
        }


def distance_to_polyline(points: FloatArray, polyline: FloatArray, chunk: int = 256
                         ) -> FloatArray:
    """Exact distance of each (N, 2) point to the closest point of an (M, 2) polyline
    (the reference that `PolylineDistance` approximates; O(N M))."""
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
