"""Closed-loop metrics on hand-made frame sequences with known answers.

The frames are synthetic SimFrames (a small object-id image, the target's truth) and
FollowerSteps (the reported mask), fed through `MetricsRecorder.on_frame`, the same
call the runner makes.
"""

from __future__ import annotations

import dataclasses
import math
import time
import tracemalloc
from dataclasses import dataclass

import numpy as np
import pytest

from fan_core.follower import FollowerState, FollowerStep
from fan_core.perception.pipeline import PerceptionState
from fan_core.types import CameraIntrinsics, Detections, Frame, Pose
from fan_sim.metrics import (
    LogHistogram,
    MetricsRecorder,
    PolylineDistance,
    distance_to_polyline,
    score_frame,
)
from fan_sim.world import SimFrame, TargetTruth

H, W = 10, 12
OBJECTS = ("car", "twin", "box")  # segmentation ids 1, 2, 3
CAR, TWIN, BOX = 1, 2, 3
INTRINSICS = CameraIntrinsics.from_fovy(60.0, W, H)
IMAGE = np.zeros((H, W, 3), np.uint8)
QUAT = np.array([1.0, 0.0, 0.0, 0.0])


def _region(x0: int, x1: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[2:6, x0:x1] = True
    return m


CAR_AT, TWIN_AT, BOX_AT = _region(0, 4), _region(6, 10), _region(3, 6)


@dataclass
class _Perception:  # what the follower's PerceptionStep carries
    target: Detections
    state: PerceptionState = PerceptionState.TRACKING


def _step(t: float, mask: np.ndarray | None) -> FollowerStep:
    if mask is None:
        target = Detections.empty(H, W)
    else:
        target = Detections(masks=mask[None], boxes=np.zeros((1, 4)), scores=np.ones(1),
                            labels=np.zeros(1, dtype=np.int64))
    return FollowerStep(t, FollowerState.FOLLOW, _Perception(target), None, None, None)


def _frame(t: float, target_xy: tuple[float, float], *, car_px: np.ndarray | None = CAR_AT,
           twin: bool = True, box: bool = False, visible_fraction: float = 1.0,
           hidden_by: str | None = None, seg: bool = True) -> SimFrame:
    labels = np.zeros((H, W), np.int32)
    if twin:
        labels[TWIN_AT] = TWIN
    if car_px is not None:
        labels[car_px] = CAR
    if box:
        labels[BOX_AT] = BOX
    pixels = int((labels == CAR).sum())
    truth = TargetTruth(
        name="car", kind="rc_car", label=CAR,
        pose=Pose(np.array([*target_xy, 0.0]), QUAT), center_px=(1.5, 3.5) if pixels else None,
        in_view=pixels > 0, in_tunnel=False, pixel_count=pixels,
        visible_fraction=visible_fraction, hidden_by=hidden_by)
    return SimFrame(Frame(IMAGE, t, INTRINSICS, None), labels if seg else None, (truth,), OBJECTS)


def _pose(xy: tuple[float, float]) -> Pose:
    return Pose(np.array([*xy, 4.0]), QUAT)


def _feed(rec: MetricsRecorder, n: int, dt: float, frame_kw, report, follower=None,
          target=None) -> None:
    """n frames at dt; frame_kw(k) -> _frame keywords, report(k) -> reported mask."""
    for k in range(n):
        t = k * dt
        txy = target(t) if target else (t, 0.0)
        fxy = follower(t) if follower else (txy[0] - 0.5, 0.2)
        rec.on_frame(_frame(t, txy, **frame_kw(k)), _step(t, report(k)), _pose(fxy))


# --------------------------------------------------------------------------- frame scores
@pytest.mark.parametrize("pred,tp,iou,lock", [
    (None, False, 0.0, None),
    (CAR_AT, True, 1.0, None),                      # exact
    (_region(1, 5), True, 12 / 20, None),           # 3 of 4 columns on the car
    (TWIN_AT, False, 0.0, "twin"),                  # all on the twin: a false lock
    (_region(4, 8), False, 0.0, "twin"),            # half ground, half twin: a lock
    (_region(3, 6), False, 4 / 24, None),           # mostly ground: fp, no lock
])
def test_score_frame(pred: np.ndarray | None, tp: bool, iou: float, lock: str | None) -> None:
    labels = np.zeros((H, W), np.int32)
    labels[CAR_AT], labels[TWIN_AT] = CAR, TWIN
    s = score_frame(pred, labels, CAR, OBJECTS)
    assert s.reported is (pred is not None)
    assert s.true_positive is tp
    assert s.iou == pytest.approx(iou)
    assert s.false_lock == lock


# --------------------------------------------------------------------------- the summary
def test_followed_well_with_one_occlusion_reacquired() -> None:
    """10 Hz, 10 s: the car drives along x at 1 m/s; the follower 0.5 m behind and 0.2 m
    beside its path; hidden by a box at 3-4 s, reacquired 0.3 s after."""
    rec = MetricsRecorder("car")

    def kw(k: int) -> dict:
        hidden = 30 <= k < 40
        return {"car_px": None if hidden else CAR_AT, "visible_fraction": 0.0 if hidden else 1.0,
                "hidden_by": "box" if hidden else None, "box": hidden}

    _feed(rec, 100, 0.1, kw, lambda k: CAR_AT if k < 30 or k >= 43 else None)
    s = rec.summary()
    assert s["following_error_mean_m"] == pytest.approx(0.2, abs=0.021)
    assert s["tracking_error_mean_m"] == pytest.approx(math.hypot(0.5, 0.2))
    assert s["tracking_error_p95_m"] == pytest.approx(math.hypot(0.5, 0.2), rel=0.01)
    assert s["detection_tp"] == 30 + 57 and s["detection_fp"] == 0
    assert s["mask_iou_mean"] == pytest.approx(1.0)
    assert s["target_in_view_fraction"] == pytest.approx(1.0)
    assert s["visible_time_s"] == pytest.approx(9.0)
    assert s["lost_time_s"] == pytest.approx(0.3) and s["lost_longest_s"] == pytest.approx(0.3)
    assert s["tracked_fraction"] == pytest.approx(87 / 90)
    assert s["false_lock_frames"] == 0 and s["false_lock_object"] is None
    (occ,) = s["occlusions"]
    assert occ == {"start_s": pytest.approx(3.0), "end_s": pytest.approx(4.0),
                   "reacquired_after_s": pytest.approx(0.3), "hidden_by": "box"}
    assert s["occlusion_stats"] == {"count": 1, "never_reacquired": 0,
                                    "reacquired_after_s_max": pytest.approx(0.3),
                                    "reacquired_after_s_mean": pytest.approx(0.3)}
    assert s["frames"] == 100


EDGE_CASES = {
    # name: (frame keywords per k, reported mask per k, expected summary values)
    "lost while visible": (
        lambda k: {}, lambda k: None if 30 <= k < 60 else CAR_AT,
        {"lost_time_s": 3.0, "lost_longest_s": 3.0, "tracked_fraction": 0.7,
         "visible_time_s": 10.0, "detection_fp": 0, "false_lock_frames": 0,
         "occlusion_stats.count": 0}),
    "false lock on a twin": (
        lambda k: {}, lambda k: TWIN_AT if k >= 80 else CAR_AT,
        {"false_lock_frames": 20, "false_lock_object": "twin", "detection_fp": 20,
         "detection_tp": 80, "lost_time_s": 0.0, "tracked_fraction": 0.8}),
    "occluded by a box": (
        lambda k: {"box": 40 <= k < 60, "visible_fraction": 0.3 if 40 <= k < 60 else 1.0,
                   "hidden_by": "box" if 40 <= k < 60 else None},
        lambda k: None if 40 <= k < 62 else CAR_AT,
        {"visible_time_s": 8.0, "lost_time_s": 0.2, "occlusion_stats.count": 1,
         "occlusion_stats.reacquired_after_s_max": 0.2, "occlusions.0.hidden_by": "box",
         "occlusions.0.start_s": 4.0, "occlusions.0.end_s": 6.0}),
    "never reacquired": (
        lambda k: {"car_px": None if 40 <= k < 60 else CAR_AT,
                   "visible_fraction": 0.0 if 40 <= k < 60 else 1.0},
        lambda k: CAR_AT if k < 40 else None,
        {"occlusions.0.reacquired_after_s": None, "occlusion_stats.never_reacquired": 1,
         # visible again from 6.0 s to the end of the run (10.0 s) without reacquisition
         "occlusion_stats.reacquired_after_s_max": 4.0, "lost_time_s": 4.0,
         "tracked_fraction": 0.5}),
    "tracked the ground": (
        lambda k: {}, lambda k: _region(3, 6) if k >= 50 else CAR_AT,
        {"detection_fp": 50, "false_lock_frames": 0, "lost_time_s": 0.0,
         "tracked_fraction": 0.5}),
}


def _lookup(summary: dict, path: str) -> object:
    value: object = summary
    for part in path.split("."):
        value = value[int(part)] if isinstance(value, list) else value[part]  # type: ignore[index]
    return value


@pytest.mark.parametrize("case", list(EDGE_CASES))
def test_edge_cases(case: str) -> None:
    kw, report, expected = EDGE_CASES[case]
    rec = MetricsRecorder("car")
    _feed(rec, 100, 0.1, kw, report)
    s = rec.summary()
    for key, value in expected.items():
        got = _lookup(s, key)
        if isinstance(value, float):
            assert got == pytest.approx(value, abs=1e-9), key
        else:
            assert got == value, key


def test_a_hovering_follower_that_lost_the_target_is_exposed() -> None:
    """The car drives along x at 1 m/s for 20 s; the follower lost it at 2 s and hovers
    where it was, on the car's track. The paper's following error stays near zero (it
    measures distance to the track, not to the car); the honest metrics do not."""
    rec = MetricsRecorder("car")
    _feed(rec, 200, 0.1,
          lambda k: {"car_px": CAR_AT if k < 35 else None},  # leaves the image at 3.5 s
          lambda k: CAR_AT if k < 20 else None,
          follower=lambda t: (min(t, 2.0), 0.0))
    s = rec.summary()
    assert s["following_error_mean_m"] < 0.03
    assert s["tracking_error_mean_m"] > 7.0
    assert s["lost_time_s"] == pytest.approx(18.0)
    assert s["tracked_fraction"] == pytest.approx(0.1)
    assert s["target_in_view_fraction"] == pytest.approx(0.175)


def test_predicted_frames_and_rejected_reports_are_counted() -> None:
    """The follower's own account: commands from the prediction, reports it refused."""
    rec = MetricsRecorder("car")
    for k in range(10):
        step = dataclasses.replace(_step(k * 0.1, CAR_AT if k < 6 else None),
                                   predicted=k >= 6, rejected=2 if k in (7, 8, 9) else 0)
        rec.on_frame(_frame(k * 0.1, (0.0, 0.0)), step, _pose((0.0, 0.0)))
    s = rec.summary()
    assert s["predicted_frames"] == 4 and s["rejected_reports"] == 6


def test_timestamps_give_the_frame_interval() -> None:
    rec = MetricsRecorder("car")
    _feed(rec, 31, 1 / 30, lambda k: {}, lambda k: None)
    assert rec.frame_interval_s == pytest.approx(1 / 30)
    assert rec.summary()["lost_time_s"] == pytest.approx(31 / 30)


def test_summary_without_frames_is_an_error() -> None:
    with pytest.raises(ValueError, match="no frames"):
        MetricsRecorder("car").summary()


def test_frames_without_segmentation_are_refused() -> None:
    with pytest.raises(ValueError, match="segmentation"):
        MetricsRecorder("car").on_frame(_frame(0.0, (0.0, 0.0), seg=False), _step(0.0, None),
                                        _pose((0.0, 0.0)))


# --------------------------------------------------------------------------- streaming
def test_distance_to_polyline_uses_segments_not_vertices() -> None:
    line = np.array([[0.0, 0.0], [10.0, 0.0]])
    d = distance_to_polyline(np.array([[5.0, 0.3], [-1.0, 0.0], [12.0, 1.0]]), line)
    np.testing.assert_allclose(d, [0.3, 1.0, np.hypot(2.0, 1.0)])


def _loop(t: np.ndarray | float, speed: float = 3.0, radius: float = 3.0) -> np.ndarray:
    """A target lapping a circle (radius 3 m) with a wobble, and a follower 0.4 s behind
    it and off to one side: xy rows."""
    a = np.asarray(t) * speed / radius
    r = radius + 0.3 * np.sin(3 * a)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)


def test_streamed_following_error_and_p95_match_the_exact_ones() -> None:
    """40 s at 30 Hz: the grid estimate within its stated bound (2.0 cm) of the exact
    polyline distance, the p95 within 1 %."""
    t = np.arange(1200) / 30.0
    target = _loop(t)
    follower = _loop(t - 0.4) * 1.04 + np.stack([0.1 * np.sin(7 * t), 0.1 * np.cos(5 * t)], 1)
    est = PolylineDistance()
    hist = LogHistogram()
    for p, q in zip(target, follower, strict=True):
        est.add_vertex(*p)
        est.add_point(*q)
        hist.add(float(np.linalg.norm(p - q)))
    exact = distance_to_polyline(follower, target).mean()
    assert est.error_bound_m == pytest.approx(0.0202, abs=1e-4)
    assert abs(est.mean() - exact) <= est.error_bound_m
    assert exact > 0.05  # a real distance, not a trivially small one
    tracking = np.linalg.norm(target - follower, axis=1)
    assert hist.quantile(0.95) == pytest.approx(np.percentile(tracking, 95), rel=0.01)
    assert hist.quantile(0.5) == pytest.approx(np.median(tracking), rel=0.01)


def test_one_hour_of_frames_in_flat_memory_and_a_fast_summary() -> None:
    """3600 s at 30 Hz (108 000 frames): no memory kept over 5 simulated minutes in the
    middle of the run (the old recorder kept every sample: about 2 MB per 5 minutes),
    and summary() at the end takes well under a second."""
    rec = MetricsRecorder("car")
    first = _frame(0.0, (0.0, 0.0))
    dt, n, window = 1 / 30, 108_000, (54_000, 63_000)
    target, follower = _loop(np.arange(n) * dt), _loop(np.arange(n) * dt - 0.4) * 1.03
    report = _step(0.0, CAR_AT)
    # One truth and one vehicle pose, moved in place frame by frame: the feed costs
    # little beside the recorder itself.
    truth, vehicle = first.truth[0], _pose((0.0, 0.0))
    grown = 0
    for k in range(n):
        if k == window[0]:
            tracemalloc.start()
        elif k == window[1]:
            grown, _ = tracemalloc.get_traced_memory()  # still held of what was allocated
            tracemalloc.stop()
        truth.pose.position[:2] = target[k]
        vehicle.position[:2] = follower[k]
        sim = SimFrame(Frame(IMAGE, k * dt, INTRINSICS, None), first.segmentation, (truth,),
                       OBJECTS)
        rec.on_frame(sim, report, vehicle)
    started = time.perf_counter()
    s = rec.summary()
    elapsed = time.perf_counter() - started
    assert s["frames"] == n and s["visible_time_s"] == pytest.approx(3600.0, rel=1e-3)
    assert grown < 20_000, f"kept {grown} bytes over 5 simulated minutes"
    assert elapsed < 1.0
    exact = distance_to_polyline(follower[:3000], target[:3000]).mean()  # laps repeat
    assert s["following_error_mean_m"] == pytest.approx(exact, abs=0.0202)
