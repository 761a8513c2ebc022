"""The perception state machine: DETECTING -> TRACKING -> LOST -> REDETECTING -> TRACKING,
human-in-the-loop prompts, empty frames, timestamps."""

from __future__ import annotations

import numpy as np
import pytest

from fan_core.config import FollowerConfig, PerceptionConfig, QuerySpec, TrackingConfig
from fan_core.perception.factory import build_pipeline
from fan_core.perception.pipeline import PerceptionState, TargetPipeline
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
