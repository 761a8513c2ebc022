"""Closed-loop metrics on hand-made sequences with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from fan_sim.metrics import MetricsRecorder, distance_to_polyline, score_frame


def _mask(x0: int, x1: int, shape=(10, 10)) -> np.ndarray:
    m = np.zeros(shape, bool)
    m[2:6, x0:x1] = True
    return m


def test_distance_to_polyline_uses_segments_not_vertices():
    line = np.array([[0.0, 0.0], [10.0, 0.0]])
    d = distance_to_polyline(np.array([[5.0, 0.3], [-1.0, 0.0], [12.0, 1.0]]), line)
    np.testing.assert_allclose(d, [0.3, 1.0, np.hypot(2.0, 1.0)])


@pytest.mark.parametrize("pred,tp,iou", [
    (None, False, 0.0),
    (_mask(0, 4), True, 1.0),          # exact
    (_mask(1, 5), True, 0.6),          # 3 of 4 columns on target
    (_mask(3, 9), False, 1 / 9),        # mostly off target: a false positive
])
def test_score_frame(pred, tp, iou):
    s = score_frame(pred, _mask(0, 4))
    assert s.true_positive is tp
    assert s.iou == pytest.approx(iou)
    assert s.reported is (pred is not None)


def test_summary_following_vs_tracking_error_and_occlusions():
    rec = MetricsRecorder()
    truth, empty = _mask(0, 4), np.zeros((10, 10), bool)
    for k in range(100):
        t = k * 0.1
        target = np.array([t, 0.0, 0.0])
        follower = np.array([t - 0.5, 0.2, 4.0])  # 0.5 m behind, 0.2 m beside the path
        occluded = 3.0 <= t < 4.0
        reacquired = t >= 4.3
        pred = truth if (not occluded and (t < 3.0 or reacquired)) else None
        rec.add(t, follower, target, empty if occluded else truth, occluded, pred)
    s = rec.summary()
    assert s["following_error_mean_m"] == pytest.approx(0.2, abs=0.01)
    assert s["tracking_error_mean_m"] == pytest.approx(np.hypot(0.5, 0.2))
    assert s["detection_fp"] == 0 and s["detection_tp"] == 30 + 57
    assert s["mask_iou_mean"] == pytest.approx(1.0)
    assert s["target_in_view_fraction"] == pytest.approx(1.0)
    (occ,) = s["occlusions"]
    assert occ["start_s"] == pytest.approx(3.0)
    assert occ["end_s"] == pytest.approx(4.0)
    assert occ["reacquired_after_s"] == pytest.approx(0.3)


def test_occlusion_never_reacquired_is_null_and_fp_counted():
    rec = MetricsRecorder()
    truth = _mask(0, 4)
    rec.add(0.0, np.zeros(3), np.zeros(3), truth, False, _mask(5, 9))  # tracked the wrong thing
    rec.add(0.1, np.zeros(3), np.zeros(3), np.zeros((10, 10), bool), True, None)
    rec.add(0.2, np.zeros(3), np.zeros(3), truth, False, None)
    s = rec.summary()
    assert s["detection_fp"] == 1
    assert s["occlusions"] == [{"start_s": 0.1, "end_s": 0.2, "reacquired_after_s": None}]


def test_summary_without_samples_is_an_error():
    with pytest.raises(ValueError, match="no samples"):
        MetricsRecorder().summary()
