"""The classical (weights-free) segmenter: automatic masks and click / box prompts."""

from __future__ import annotations

import numpy as np
import pytest

from fan_core.perception.segmentation.classical import ClassicalSegmenter
from fan_core.types import mask_iou
from fan_testing.synthetic import Blob

BLUE = Blob("blue", (40, 60, 200), (250.0, 60.0), (30.0, 20.0), 10.0)


def test_segments_contain_each_object(scene) -> None:
    image, masks = scene(car_x=80.0, car_y=60.0, angle=30.0, extra=(BLUE,))
    seg = ClassicalSegmenter()
    segs = seg.segment(image)
    assert segs.dtype == bool and segs.shape[1:] == (240, 320)
    for name in ("car", "blue", "tunnel"):
        assert max(mask_iou(s, masks[name]) for s in segs) >= 0.8, name
    # The regions alone tile the image: no pixel in two of them.
    labels, n = seg.regions(image)
    assert labels.min() >= 1 and labels.max() <= n + 1


def test_objects_are_whole_multi_coloured_things(scene) -> None:
    """A red car with a black window band: the regions split it, the object mask does not."""
    window = Blob("window", (15, 15, 25), (80.0, 60.0), (4.0, 12.0), 0.0)
    image, masks = scene(car_x=80.0, car_y=60.0, extra=(window,))
    whole = masks["car"] | masks["window"]
    segs = ClassicalSegmenter().segment(image)
    assert max(mask_iou(s, whole) for s in segs) >= 0.85
    labels, _ = ClassicalSegmenter().regions(image)
    assert len(np.unique(labels[whole[::2, ::2]])) >= 3  # body halves + window (half res)


@pytest.mark.parametrize(("rgb", "count"), [((90, 90, 90), 1), ((0, 0, 0), 1)])
def test_uniform_image_is_one_segment(rgb: tuple[int, int, int], count: int) -> None:
    segs = ClassicalSegmenter().segment(np.full((60, 80, 3), rgb, dtype=np.uint8))
    assert len(segs) == count and segs[0].all()


def test_max_masks_and_min_area(scene) -> None:
    image, _ = scene()
    assert len(ClassicalSegmenter(max_masks=2).segment(image)) == 2
    big_only = ClassicalSegmenter(min_area_px=1000).segment(image)
    assert len(big_only) >= 1
    assert (big_only.reshape(len(big_only), -1).sum(axis=1) >= 1000).all()


@pytest.mark.parametrize(("point", "name"), [((60.0, 120.0), "car"), ((180.0, 100.0), "tunnel")])
def test_click_prompt(scene, point: tuple[float, float], name: str) -> None:
    image, masks = scene()
    mask = ClassicalSegmenter().segment_prompt(image, point=point)
    assert mask_iou(mask, masks[name]) >= 0.8


@pytest.mark.parametrize(("car", "box"), [
    ((60.0, 120.0), (44.0, 110.0, 76.0, 130.0)),  # loose
    ((60.0, 120.0), (47.0, 113.0, 73.0, 127.0)),  # tight
    ((60.0, 120.0), (52.0, 116.0, 69.0, 125.0)),  # drawn inside the object
    ((10.0, 6.0), (0.0, 0.0, 26.0, 16.0)),  # at the image corner, partly outside
])
def test_box_prompt(scene, car: tuple[float, float], box: tuple[float, float, float, float]
                    ) -> None:
    image, masks = scene(car_x=car[0], car_y=car[1])
    mask = ClassicalSegmenter().segment_prompt(image, box=np.array(box))
    assert mask_iou(mask, masks["car"]) >= 0.85


def test_box_prompt_on_uniform_image_falls_back_to_the_box() -> None:
    image = np.full((60, 80, 3), 90, dtype=np.uint8)
    mask = ClassicalSegmenter().segment_prompt(image, box=np.array([10.0, 10.0, 30.0, 20.0]))
    assert mask.sum() > 0 and not mask[40:, :].any()


def test_prompt_errors(scene) -> None:
    image, _ = scene()
    seg = ClassicalSegmenter()
    with pytest.raises(ValueError, match="point"):
        seg.segment_prompt(image)
    with pytest.raises(ValueError, match="outside"):
        seg.segment_prompt(image, point=(500.0, 10.0))
    with pytest.raises(ValueError, match="scale"):
        ClassicalSegmenter(scale=0)


@pytest.mark.parametrize("light", [1.0, 0.5, 0.22])  # 0.22: a frame's mean 0.09
def test_a_click_takes_the_object_in_dim_light(scene, light: float) -> None:
    """At dusk (a frame's mean 0.09 of 1, a daylit one's 0.34) colour differences shrink
    with the light: without the frame brought up to a daylit mean first, a red car's
    blurred edge against the grass fell under the edge threshold and its colour among the
    ground's, and a click on it took the whole frame."""
    import cv2

    image, masks = scene(car_x=120.0, car_y=60.0)
    dim = cv2.blur(image.astype(np.float32) * light, (3, 3))
    noise = np.random.default_rng(0).normal(0.0, 1.5, dim.shape)
    dim = np.clip(dim + noise, 0, 255).astype(np.uint8)
    mask = ClassicalSegmenter().segment_prompt(dim, point=(120.0, 60.0))
    assert mask_iou(mask, masks["car"]) >= 0.8
