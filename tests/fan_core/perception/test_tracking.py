"""The mask tracker: follows, gates, declares LOST under occlusion, re-detects itself."""

from __future__ import annotations

import numpy as np
import pytest

from fan_core.config import TrackingConfig
from fan_core.perception.descriptors.color import ColorDescriptor
from fan_core.perception.detection import PixelDetector
from fan_core.perception.prior import TargetPrior
from fan_core.perception.query import encode_queries
from fan_core.perception.tracking import MaskTracker, TrackerParams
from fan_core.types import mask_iou
from fan_testing.synthetic import Blob


@pytest.fixture(scope="module")
def backend() -> ColorDescriptor:
    return ColorDescriptor()


def _start(scene, backend, specs, x: float = 60.0, params: TrackerParams | None = None,
           extra=()):
    reference, _ = scene()  # the clicks are on this frame (car at x = 60)
    queries = encode_queries(specs, reference, backend)
    image, _ = scene(car_x=x, extra=extra)
    dmap = backend.describe(image)
    det = PixelDetector(alpha=0.5).detect(image, dmap, queries)
    tracker = MaskTracker(params or TrackerParams(alpha=0.5))
    tracker.start(det.masks[0], dmap, 0.0, anchor=queries.target_vector)
    return tracker, queries


def test_follows_a_moving_target(scene, backend, click_specs) -> None:
    tracker, queries = _start(scene, backend, click_specs)
    ious = []
    for i in range(1, 30):  # 3 px per frame, turning: 90 px/s
        image, masks = scene(car_x=60.0 + 3 * i, car_y=120.0 - 1.5 * i, angle=2.0 * i)
        res = tracker.update(image, backend.describe(image), queries, i / 30)
        assert not res.lost and res.found is not None
        ious.append(mask_iou(res.mask, masks["car"]))
        assert res.confidence >= 0.7
    assert min(ious) >= 0.8
    vu, vv = tracker.velocity_px_s
    assert vu == pytest.approx(90.0, abs=20.0) and vv == pytest.approx(-45.0, abs=20.0)


def test_declares_lost_in_the_tunnel_without_drifting(scene, backend, click_specs) -> None:
    """The car drives into the tunnel: tracked while mostly visible, LOST once mostly hidden,
    and no frame's mask ever lies on the tunnel or the ground."""
    tracker, queries = _start(scene, backend, click_specs, x=120.0)
    lost_at = None
    for i in range(1, 40):
        x = 120.0 + 2.0 * i  # the car's front reaches the tunnel (x = 160) at i = 14
        image, masks = scene(car_x=x)
        res = tracker.update(image, backend.describe(image), queries, i / 30)
        visible = masks["car"].sum() / 312.0
        if res.mask is not None:
            off_target = (res.mask & ~masks["car"]).sum()
            assert off_target <= 0.2 * res.mask.sum()
            assert not (res.mask & masks["tunnel"]).sum() > 10
        if visible > 0.8:
            assert not res.lost and res.confidence >= 0.5
        if res.lost and lost_at is None:
            lost_at = i
            assert visible < 0.5  # not before the car is mostly hidden
    assert lost_at is not None and lost_at <= 30  # fully hidden from i = 26: 3 frames later


def test_gating_ignores_a_look_alike_far_away(scene, backend, click_specs) -> None:
    twin = Blob("twin", (200, 40, 40), (260.0, 200.0), (24.0, 12.0), 0.0)
    tracker, queries = _start(scene, backend, click_specs, extra=(twin,))
    for i in range(1, 15):
        image, masks = scene(car_x=60.0 + 2 * i, extra=(twin,))
        res = tracker.update(image, backend.describe(image), queries, i / 30)
        assert mask_iou(res.mask, masks["car"]) >= 0.8
        assert not (res.mask & masks["twin"]).any()


def test_tracker_level_search_reacquires_near_the_prediction(scene, backend, click_specs
                                                             ) -> None:
    params = TrackerParams(TrackingConfig(lost_after_frames=2, search_growth=11.0), alpha=0.5)
    tracker, queries = _start(scene, backend, click_specs, params=params)
    for i in range(1, 5):
        image, _ = scene(car_x=60.0 + 2 * i)
        tracker.update(image, backend.describe(image), queries, i / 30)
    t = 5
    empty, _ = scene(car_x=None)
    while not tracker.lost:
        tracker.update(empty, backend.describe(empty), queries, t / 30)
        t += 1
    assert tracker.lost
    # Still hidden: nothing to find.
    assert tracker.search(empty, backend.describe(empty), queries, t / 30).found is None
    # It reappears 40 px further on: within the widening gate.
    image, masks = scene(car_x=110.0)
    res = tracker.search(image, backend.describe(image), queries, (t + 10) / 30)
    assert res.found is not None and not res.lost and not tracker.lost
    assert mask_iou(res.mask, masks["car"]) >= 0.8
    # Tracking resumes.
    image, masks = scene(car_x=112.0)
    res = tracker.update(image, backend.describe(image), queries, (t + 11) / 30)
    assert mask_iou(res.mask, masks["car"]) >= 0.8


def test_tracker_level_search_ignores_objects_outside_the_gate(scene, backend, click_specs
                                                               ) -> None:
    params = TrackerParams(TrackingConfig(lost_after_frames=1, search_growth=0.6), alpha=0.5)
    tracker, queries = _start(scene, backend, click_specs, params=params)
    empty, _ = scene(car_x=None)
    tracker.update(empty, backend.describe(empty), queries, 1 / 30)
    assert tracker.lost
    image, _ = scene(car_x=280.0, car_y=200.0)  # far from where it was lost
    assert tracker.search(image, backend.describe(image), queries, 2 / 30).found is None


def test_update_before_start_is_an_error(scene, backend) -> None:
    image, _ = scene()
    with pytest.raises(RuntimeError, match="start"):
        MaskTracker().update(image, backend.describe(image), None, 0.0)
    with pytest.raises(ValueError, match="empty"):
        MaskTracker().start(np.zeros((240, 320), bool), backend.describe(image), 0.0)


def _centroid(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean() + 0.5, ys.mean() + 0.5])


@pytest.mark.parametrize("with_prior", [False, True])
def test_a_twin_touching_the_target_is_split_off_its_mask(scene, backend, click_specs,
                                                           with_prior: bool) -> None:
    """A same-coloured twin closes in from below, drives alongside touching the car
    (one component on the grid from 2 px apart) and leaves: the reported mask stays the
    car's, its centroid within 1 px of the car's (the merged mask's lies 6.7-7.7 px off,
    half-way to the twin), with at most 2 % of it on the twin (the merged one: half)."""
    tracker, queries = _start(scene, backend, click_specs)
    touching = 0
    for i in range(1, 40):
        x = 60.0 + 2 * i
        gap = max(0.0, abs(i - 20) - 8.0)  # touching (13 px apart) from i = 12 to 28
        twin = Blob("twin", (200, 40, 40), (x + 3.0, 133.0 + gap), (24.0, 12.0), 0.0)
        image, masks = scene(car_x=x, extra=(twin,))
        prior = TargetPrior((x, 120.0), np.diag([9.0, 9.0]), px_per_m=60.0) \
            if with_prior else None
        res = tracker.update(image, backend.describe(image), queries, i / 30, prior)
        assert res.found is not None and not res.lost
        touching += gap == 0.0
        err = np.linalg.norm(_centroid(res.mask) - _centroid(masks["car"]))
        assert err < 1.0, (i, err)
        assert (res.mask & masks["twin"]).sum() <= 0.02 * res.mask.sum(), i
    assert touching == 17


def test_a_target_coming_out_fast_after_waiting_half_hidden_is_not_split(
        scene, backend, click_specs) -> None:
    """The car waits half under the tunnel (0.5 s: the half is learnt as its size), then
    backs out at 10 px a frame: its mask grows to 1.8x that size in one frame. That is
    the car seen whole again (as large as it was before), not a look-alike touching it:
    the mask stays the whole car (IoU >= 0.95; split by the half's shape, 0.36-0.55)."""
    tracker, queries = _start(scene, backend, click_specs, x=130.0)
    xs = [130.0 + 2 * i for i in range(1, 16)] + [160.0] * 15 + [150.0, 140.0, 130.0]
    for i, x in enumerate(xs, 1):
        image, masks = scene(car_x=x)
        res = tracker.update(image, backend.describe(image), queries, i / 30)
        if i > 30:
            assert res.found is not None and mask_iou(res.mask, masks["car"]) >= 0.95, i


def test_a_refined_mask_that_leaves_the_gate_is_not_reported(
        scene, backend, click_specs, monkeypatch: pytest.MonkeyPatch) -> None:
    """The gate passes a grid component, but refinement keeps only the parts touching its
    eroded core: of a component bridging the car and a twin, that can be the twin's part
    alone (seen on a held-out twin crossing: the whole mask on the twin, 25 px from the
    prediction). Such a mask is a jump, not the target: that frame reports nothing
    (one rejection), and the next, refined as usual, is the car again. (The twin stands
    beyond the gate, 80 px off; refinement is made to return its mask.)"""
    import fan_core.perception.tracking as tracking

    tracker, queries = _start(scene, backend, click_specs)
    for i in range(1, 6):
        image, _ = scene(car_x=60.0 + 2 * i)
        tracker.update(image, backend.describe(image), queries, i / 30)
    twin = Blob("twin", (200, 40, 40), (72.0, 200.0), (24.0, 12.0), 0.0)  # 80 px below
    image, masks = scene(car_x=72.0, extra=(twin,))
    real = tracking.frame_mask
    monkeypatch.setattr(tracking, "frame_mask",
                        lambda grid, dmap, img=None, bg=None: real(dmap.grid_mask(masks["twin"]),
                                                                   dmap))
    res = tracker.update(image, backend.describe(image), queries, 6 / 30)
    assert res.found is None and res.rejected == 1
    monkeypatch.setattr(tracking, "frame_mask", real)
    image, masks = scene(car_x=74.0, extra=(twin,))
    res = tracker.update(image, backend.describe(image), queries, 7 / 30)
    assert res.found is not None and mask_iou(res.mask, masks["car"]) >= 0.8


@pytest.mark.parametrize("with_scale", [True, False])
def test_a_target_that_shrinks_with_the_ground_scale_keeps_its_confidence(
        scene, backend, click_specs, with_scale: bool) -> None:
    """Swept from the image's edge to its centre by the vehicle's tilt, a car's area halves
    in half a second (the pinhole's stretch off its axis: measured 470 -> 230 pixels, the
    ground scale 71 -> 49 px/m, in the closed loop its confidence fell to 0.49, below
    min_confidence, and it was lost in plain view). Given that scale in the prior, the
    area confidence compares with is carried over: confidence >= 0.8 while the car
    shrinks to 0.36 of its area in 0.67 s; without it, it sags to 0.73-0.76."""
    tracker, queries = _start(scene, backend, click_specs, x=80.0)
    confidence = []
    for i in range(1, 21):
        k = 1.0 - 0.02 * i  # linear size 1 -> 0.6
        car = Blob("car", (200, 40, 40), (80.0, 120.0), (24.0 * k, 12.0 * k), 0.0)
        image, masks = scene(car_x=None, extra=(car,))
        prior = TargetPrior(px_per_m=70.0 * k) if with_scale else None
        res = tracker.update(image, backend.describe(image), queries, i / 30, prior=prior)
        assert res.found is not None and mask_iou(res.mask, masks["car"]) >= 0.8, i
        confidence.append(res.confidence)
    if with_scale:
        assert min(confidence) >= 0.8
    else:
        assert min(confidence) <= 0.77
