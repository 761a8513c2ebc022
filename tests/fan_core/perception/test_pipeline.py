"""The perception state machine: DETECTING -> TRACKING -> LOST -> REDETECTING -> TRACKING,
human-in-the-loop prompts, empty frames, timestamps."""

from __future__ import annotations

import numpy as np
import pytest

from fan_core.config import FollowerConfig, PerceptionConfig, QuerySpec, TrackingConfig
from fan_core.perception.factory import build_pipeline
from fan_core.perception.pipeline import PerceptionState, TargetPipeline
from fan_core.perception.prior import TargetPrior
from fan_core.types import mask_iou
from fan_testing.synthetic import Blob, as_frame

D, T, L, R = (PerceptionState.DETECTING, PerceptionState.TRACKING, PerceptionState.LOST,
              PerceptionState.REDETECTING)


def _pipeline(scene, specs, level: str = "auto", segmenter: bool = True, seed: bool = False,
              **tracking) -> TargetPipeline:
    ref, _ = scene()
    cfg = FollowerConfig(perception=PerceptionConfig(queries=specs, alpha=0.5),
                         tracking=TrackingConfig(redetection=level, **tracking))
    pipe = build_pipeline(cfg, ref, seed_target=seed)
    if not segmenter:
        pipe.segmenter = None
    return pipe


def _run(pipe: TargetPipeline, scene, xs: list[float | None], start: int = 0):
    outs = []
    for i, x in enumerate(xs, start):
        image, masks = scene(car_x=x, tunnel=False)
        outs.append((pipe.process(as_frame(image, i)), masks))
    return outs


def test_full_cycle_through_an_occlusion(scene, click_specs) -> None:
    pipe = _pipeline(scene, click_specs)
    # absent (3) -> visible (10) -> hidden (8) -> visible again (10)
    xs = [None] * 3 + [80.0 + 2 * i for i in range(10)] + [None] * 8 + \
         [130.0 + 2 * i for i in range(10)]
    outs = _run(pipe, scene, xs)
    states = [o.state for o, _ in outs]
    assert states[:3] == [D, D, D]
    assert states[3:13] == [T] * 10  # detected at once, then tracked
    # Lost after lost_after_frames (3) frames without the target, re-detecting after that.
    assert states[13:16] == [T, T, L]
    assert states[16:21] == [R] * 5
    assert states[21:] == [T] * 10  # reacquired on the first frame it is visible again
    for out, masks in outs:
        assert len(out.target) == (1 if out.state is T and masks["car"].any() else 0)
        if len(out.target):
            assert mask_iou(out.target.masks[0], masks["car"]) >= 0.8
            assert 0.5 <= out.confidence <= 1.0
            assert out.target.label_names == ("target", "ground", "tunnel")
            assert out.target.labels[0] == 0
            assert out.target.boxes.shape == (1, 4)
        assert out.timestamp == pytest.approx(out.frame_index / 30.0)
        assert out.descriptors.grid_size == (60, 80)
        assert out.timings_ms["descriptors"] > 0


def test_empty_frames_keep_detecting(scene, click_specs) -> None:
    pipe = _pipeline(scene, click_specs)
    for i, image in enumerate([np.zeros((240, 320, 3), np.uint8),
                               np.full((240, 320, 3), 200, np.uint8), scene(car_x=None)[0]]):
        out = pipe.process(as_frame(image, i))
        assert out.state is D and len(out.target) == 0 and out.confidence == 0.0
        assert out.target.masks.shape == (0, 240, 320)


def test_human_level_waits_for_a_click(scene, click_specs) -> None:
    pipe = _pipeline(scene, click_specs, level="human")
    outs = _run(pipe, scene, [60.0 + i for i in range(5)] + [None] * 6 + [120.0, 121.0])
    states = [o.state for o, _ in outs]
    assert states[:5] == [T] * 5 and states[5:8] == [T, T, L]
    assert states[8:] == [L] * 5  # the car is back (frames 11, 12) but nobody clicked
    assert pipe.waiting_for_human
    pipe.provide_click(121.0, 120.0)  # on the last frame shown
    assert not pipe.waiting_for_human
    out, masks = _run(pipe, scene, [122.0], start=13)[0]
    assert out.state is T and mask_iou(out.target.masks[0], masks["car"]) >= 0.8


@pytest.mark.parametrize("segmenter", [True, False])
@pytest.mark.parametrize("prompt", ["click", "box"])
def test_no_queries_the_user_picks_the_target(scene, prompt: str, segmenter: bool) -> None:
    pipe = _pipeline(scene, (), segmenter=segmenter)
    assert pipe.queries is None and pipe.waiting_for_human
    outs = _run(pipe, scene, [60.0, 61.0])
    assert all(o.state is D and len(o.target) == 0 for o, _ in outs)
    if prompt == "click":
        pipe.provide_click(61.0, 120.0)
    else:
        pipe.provide_box((45.0, 110.0, 78.0, 131.0))
    outs = _run(pipe, scene, [62.0 + i for i in range(5)], start=2)
    for out, masks in outs:
        assert out.state is T and mask_iou(out.target.masks[0], masks["car"]) >= 0.8
    assert pipe.queries is not None and pipe.queries.labels == ("target",)


def test_a_click_switches_the_target(scene, click_specs) -> None:
    """While tracking the car, the user clicks a blue car: that is the target now."""
    blue = Blob("blue", (40, 60, 200), (250.0, 60.0), (24.0, 12.0), 0.0)
    pipe = _pipeline(scene, click_specs)
    for i in range(2):
        pipe.process(as_frame(scene(car_x=60.0 + i, extra=(blue,))[0], i))
    pipe.provide_click(250.0, 60.0)
    for i in range(2, 6):
        image, masks = scene(car_x=60.0 + i, extra=(blue,))
        out = pipe.process(as_frame(image, i))
        assert out.state is T and mask_iou(out.target.masks[0], masks["blue"]) >= 0.8
    assert float(pipe.queries.target_vector @ pipe.backend.describe(image).pool(masks["blue"])
                 ) > 0.9


def test_bad_prompts(scene, click_specs) -> None:
    pipe = _pipeline(scene, click_specs)
    with pytest.raises(ValueError, match="x1 > x0"):
        pipe.provide_box((10.0, 10.0, 5.0, 20.0))
    _run(pipe, scene, [60.0])
    pipe.provide_click(500.0, 10.0)
    with pytest.raises(ValueError, match="outside"):
        _run(pipe, scene, [61.0], start=1)


def test_reset_detects_again(scene, click_specs) -> None:
    pipe = _pipeline(scene, click_specs)
    _run(pipe, scene, [60.0, 61.0])
    assert pipe.state is T and len(pipe.memory) == 1
    pipe.reset()
    assert pipe.state is D and len(pipe.memory) == 0
    out, _ = _run(pipe, scene, [62.0], start=2)[0]
    assert out.state is T


def test_single_query_pipeline_at_the_paper_alpha(scene) -> None:
    ref, _ = scene()
    cfg = PerceptionConfig(queries=(QuerySpec(label="target", kind="click", pixel=(60, 120)),),
                           alpha=0.6)
    pipe = build_pipeline(cfg, ref)
    outs = _run(pipe, scene, [60.0 + 2 * i for i in range(8)])
    assert all(o.state is T for o, _ in outs)
    assert min(mask_iou(o.target.masks[0], m["car"]) for o, m in outs) >= 0.8


def test_seeded_pipeline_tracks_the_clicked_object_not_a_better_match(scene, click_specs
                                                                       ) -> None:
    """A look-alike of the very same colour is in view and, being plain, matches the query
    as well as the car: detection could pick either, the click says which one."""
    twin = Blob("twin", (200, 40, 40), (260.0, 60.0), (30.0, 16.0), 0.0)
    ref, _ = scene(extra=(twin,))
    cfg = FollowerConfig(perception=PerceptionConfig(queries=click_specs, alpha=0.5))
    for seed, expected in ((True, "car"), (False, None)):
        pipe = build_pipeline(cfg, ref, seed_target=seed)
        image, masks = scene(car_x=61.0, extra=(twin,))
        out = pipe.process(as_frame(image, 1))
        assert out.state is T
        if expected:
            assert mask_iou(out.target.masks[0], masks["car"]) >= 0.8
            assert len(out.candidates) == 1  # tracked from the seed, no detection ran
        else:
            assert len(out.candidates) == 2  # detected: both are candidates


# -- the follower's prior: motion gate, look-alikes (issue #10) -------------------------

TWIN_RGB = (200, 40, 40)  # the car's own colour


def _gate(u: float, v: float, sigma_px: float = 8.0) -> TargetPrior:
    return TargetPrior((u, v), np.eye(2) * sigma_px ** 2, gate_sigma=4.0, px_per_m=52.0)


def _lose(pipe: TargetPipeline, scene, start: int, x: float = 80.0) -> int:
    """Track the car at x for a few frames, then hide it until the pipeline searches."""
    i = start
    for k in range(4):
        pipe.process(as_frame(scene(car_x=x + k, tunnel=False)[0], i))
        i += 1
    while pipe.state is not R:
        pipe.process(as_frame(scene(car_x=None, tunnel=False)[0], i))
        i += 1
    return i


def test_redetection_refuses_a_look_alike_outside_the_motion_gate(scene, click_specs) -> None:
    twin = Blob("twin", TWIN_RGB, (250.0, 190.0), (24.0, 12.0), 0.0)
    pipe = _pipeline(scene, click_specs, seed=True)
    i = _lose(pipe, scene, 0)
    # Only the twin in view, far from where the car is expected (x = 130): refused and
    # reported, frame after frame, however long the car stays away.
    for k in range(10):
        image, masks = scene(car_x=None, tunnel=False, extra=(twin,))
        out = pipe.process(as_frame(image, i + k), prior=_gate(130.0, 120.0))
        assert out.state is R and len(out.target) == 0
        assert out.rejected == 1
        assert len(out.lookalikes) == 1
        np.testing.assert_allclose(out.lookalikes[0].centroid, (250.0, 190.0), atol=2.0)
    # The car comes back where it is expected: taken, the twin is not.
    image, masks = scene(car_x=128.0, tunnel=False, extra=(twin,))
    out = pipe.process(as_frame(image, i + 10), prior=_gate(130.0, 120.0))
    assert out.state is T and mask_iou(out.target.masks[0], masks["car"]) >= 0.8
    np.testing.assert_allclose(out.centroid, (128.0, 120.0), atol=1.5)


def test_redetection_refuses_a_known_look_alike_inside_the_gate(scene, click_specs) -> None:
    """A twin parked where the car will come out: inside the gate, but the follower knows
    it (avoid_px) and the pipeline waits for the car."""
    twin = Blob("twin", TWIN_RGB, (140.0, 140.0), (24.0, 12.0), 0.0)
    pipe = _pipeline(scene, click_specs, seed=True)
    i = _lose(pipe, scene, 0)
    wide = TargetPrior((130.0, 125.0), np.eye(2) * 15.0 ** 2, 4.0, 52.0,
                       avoid_px=((140.0, 140.0, 8.0),))
    out = pipe.process(as_frame(scene(car_x=None, tunnel=False, extra=(twin,))[0], i),
                       prior=wide)
    assert out.state is R and out.rejected == 1 and len(out.target) == 0
    image, masks = scene(car_x=118.0, car_y=112.0, tunnel=False, extra=(twin,))
    out = pipe.process(as_frame(image, i + 1), prior=wide)
    assert out.state is T and mask_iou(out.target.masks[0], masks["car"]) >= 0.8


def test_redetection_reports_a_candidate_the_follower_does_not_admit_as_a_look_alike(
        scene, click_specs) -> None:
    """A twin inside the gate, unknown to the follower, that its own check refuses (while
    the car is hidden: nothing of the cover behind it): reported as a look-alike, never
    as the target, so the follower can watch it; the car, admitted, is taken."""
    twin = Blob("twin", TWIN_RGB, (140.0, 140.0), (24.0, 12.0), 0.0)
    pipe = _pipeline(scene, click_specs, seed=True)
    i = _lose(pipe, scene, 0)
    wide = TargetPrior((130.0, 125.0), np.eye(2) * 15.0 ** 2, 4.0, 52.0,
                       admits=lambda pixel: pixel[1] < 130.0)
    out = pipe.process(as_frame(scene(car_x=None, tunnel=False, extra=(twin,))[0], i),
                       prior=wide)
    assert out.state is R and out.rejected == 1 and len(out.target) == 0
    assert len(out.lookalikes) == 1
    np.testing.assert_allclose(out.lookalikes[0].centroid, (140.0, 140.0), atol=2.0)
    image, masks = scene(car_x=118.0, car_y=112.0, tunnel=False, extra=(twin,))
    out = pipe.process(as_frame(image, i + 1), prior=wide)
    assert out.state is T and mask_iou(out.target.masks[0], masks["car"]) >= 0.8


def test_tracking_refuses_a_jump_the_prior_does_not_allow(scene, click_specs) -> None:
    """The car vanishes and a twin shows 40 px away, within the tracker's own gate (3 car
    sizes): without a prior the track jumps onto it, with the follower's prior it does not."""
    twin = Blob("twin", TWIN_RGB, (140.0, 120.0), (24.0, 12.0), 0.0)
    for with_prior in (False, True):
        pipe = _pipeline(scene, click_specs, seed=True)
        for k in range(4):
            pipe.process(as_frame(scene(car_x=100.0, tunnel=False)[0], k),
                         prior=_gate(100.0, 120.0) if with_prior else None)
        image, masks = scene(car_x=None, tunnel=False, extra=(twin,))
        out = pipe.process(as_frame(image, 4), prior=_gate(100.0, 120.0) if with_prior else None)
        if with_prior:
            assert len(out.target) == 0 and out.rejected == 1
        else:
            assert mask_iou(out.target.masks[0], masks["twin"]) >= 0.8


def test_look_alikes_are_reported_while_tracking(scene, click_specs) -> None:
    twin = Blob("twin", TWIN_RGB, (250.0, 60.0), (24.0, 12.0), 0.0)
    pipe = _pipeline(scene, click_specs, seed=True, lookalike_check_s=0.2)
    seen = []
    for k in range(13):
        image, masks = scene(car_x=60.0 + k, extra=(twin,))
        out = pipe.process(as_frame(image, k), prior=_gate(60.0 + k, 120.0))
        assert mask_iou(out.target.masks[0], masks["car"]) >= 0.8
        if out.lookalikes:
            seen.append(k)
            np.testing.assert_allclose(out.lookalikes[0].centroid, (250.0, 60.0), atol=2.0)
    assert seen == [0, 6, 12]  # on the first tracked frame, then every 0.2 s (6 frames)


def test_visible_fraction_falls_as_the_car_slides_under_the_tunnel(scene, click_specs
                                                                   ) -> None:
    pipe = _pipeline(scene, click_specs)
    fractions = []
    for k in range(16):  # the car's front reaches the tunnel (x = 160) at x = 148
        image, masks = scene(car_x=130.0 + 2.0 * k)
        out = pipe.process(as_frame(image, k))
        if len(out.target):
            fractions.append((masks["car"].sum() / 312.0, out.visible_fraction))
    assert fractions[0][1] == pytest.approx(1.0, abs=0.05)
    partly = [(truth, got) for truth, got in fractions if truth < 0.8]
    assert partly and all(abs(got - truth) < 0.15 for truth, got in partly)


def test_redetection_splits_the_car_off_a_twin_touching_it(scene, click_specs) -> None:
    """The car comes back with a twin touching it alongside: one detection, centred
    between the two (7 px off the car, outside an 8 px gate's middle) and twice its
    size. Split by the car's last shape at the prediction, the car's part is taken (its
    centroid within 1 px) and the twin's part reported as a look-alike."""
    twin = Blob("twin", TWIN_RGB, (133.0, 133.0), (24.0, 12.0), 0.0)
    pipe = _pipeline(scene, click_specs, seed=True)
    i = _lose(pipe, scene, 0)
    image, masks = scene(car_x=130.0, tunnel=False, extra=(twin,))
    prior = _gate(130.0, 120.0, sigma_px=1.5)
    out = pipe.process(as_frame(image, i), prior=prior)
    assert out.state is T and out.centroid is not None
    ys, xs = np.nonzero(masks["car"])
    np.testing.assert_allclose(out.centroid, (xs.mean() + 0.5, ys.mean() + 0.5), atol=1.0)
    assert (out.target.masks[0] & masks["twin"]).sum() <= 0.02 * masks["car"].sum()
    assert len(out.lookalikes) == 1
    np.testing.assert_allclose(out.lookalikes[0].centroid, (133.5, 133.5), atol=1.5)


def test_a_twin_touching_the_car_is_reported_while_tracking(scene, click_specs) -> None:
    """Tracking the car with a twin touching it alongside (one detection over both): the
    look-alike check reports the twin's part, where the twin is."""
    twin = Blob("twin", TWIN_RGB, (63.0, 133.0), (24.0, 12.0), 0.0)
    pipe = _pipeline(scene, click_specs, seed=True, lookalike_check_s=0.2)
    for k in range(6):  # closing in from 150 (checked at frame 0) to 135
        image, masks = scene(car_x=60.0, extra=(Blob("twin", TWIN_RGB, (63.0, 150.0 - 3 * k),
                                                     (24.0, 12.0), 0.0),))
        pipe.process(as_frame(image, k), prior=_gate(60.0, 120.0))
    image, masks = scene(car_x=60.0, extra=(twin,))
    out = pipe.process(as_frame(image, 6), prior=_gate(60.0, 120.0))  # checked again
    assert (out.target.masks[0] & masks["twin"]).sum() <= 0.02 * masks["car"].sum()
    assert len(out.lookalikes) == 1
    np.testing.assert_allclose(out.lookalikes[0].centroid, (63.5, 133.5), atol=2.0)
