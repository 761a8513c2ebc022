"""Pixel-level (DINO-SOLO) and mask-level detection on synthetic top-down scenes."""

from __future__ import annotations

import numpy as np
import pytest

from fan_core.config import QuerySpec
from fan_core.perception.descriptors.color import ColorDescriptor
from fan_core.perception.detection import MaskDetector, PixelDetector
from fan_core.perception.query import QuerySet, encode_queries
from fan_core.perception.segmentation.classical import ClassicalSegmenter
from fan_core.types import mask_iou
from fan_testing.synthetic import Blob

BLUE_CAR = Blob("blue", (40, 60, 200), (220.0, 60.0), (24.0, 12.0), 0.0)
ORANGE_CAR = Blob("orange", (230, 130, 40), (250.0, 190.0), (24.0, 12.0), -30.0)


@pytest.fixture(scope="module")
def backend() -> ColorDescriptor:
    return ColorDescriptor()


@pytest.fixture(params=["pixel", "mask"])
def detector(request):
    if request.param == "pixel":
        return PixelDetector(alpha=0.5)
    return MaskDetector(ClassicalSegmenter(), alpha=0.5)


@pytest.mark.parametrize("angle", [0.0, 25.0, 90.0])
def test_detects_the_target_with_iou(scene, backend, click_specs, detector, angle: float
                                     ) -> None:
    ref, _ = scene()
    queries = encode_queries(click_specs, ref, backend)
    image, masks = scene(car_x=100.0, car_y=170.0, angle=angle, extra=(BLUE_CAR, ORANGE_CAR))
    det = detector.detect(image, backend.describe(image), queries)
    assert len(det) == 1  # neither distractor nor the tunnel or ground
    assert det.label_names == ("target", "ground", "tunnel")
    assert det.labels[0] == 0
    assert 0.5 <= det.scores[0] <= 1.0
    assert mask_iou(det.masks[0], masks["car"]) >= 0.85
    x0, y0, x1, y1 = det.boxes[0]
    assert x0 <= 100 <= x1 and y0 <= 170 <= y1


def test_refinement_sharpens_pixel_masks(scene, backend, click_specs) -> None:
    ref, _ = scene()
    queries = encode_queries(click_specs, ref, backend)
    image, masks = scene(car_x=101.0, car_y=171.0, angle=15.0)
    dmap = backend.describe(image)
    coarse = PixelDetector(alpha=0.5, refine=False).detect(image, dmap, queries)
    sharp = PixelDetector(alpha=0.5).detect(image, dmap, queries)
    # A 12-pixel-wide object is 3 cells of the stride-4 grid: the grid alone is coarse.
    assert mask_iou(coarse.masks[0], masks["car"]) >= 0.4
    assert mask_iou(sharp.masks[0], masks["car"]) >= mask_iou(coarse.masks[0], masks["car"]) + 0.15


@pytest.mark.parametrize("distractor", [BLUE_CAR, ORANGE_CAR])
def test_single_query_no_false_positive_on_other_colours(scene, backend, distractor) -> None:
    """Only the target's query, threshold 0.6 (the paper's single-query alpha)."""
    ref, _ = scene()
    queries = encode_queries([QuerySpec(label="target", kind="click", pixel=(60.0, 120.0))],
                             ref, backend)
    image, _ = scene(car_x=None, extra=(distractor,))
    for det in (PixelDetector(alpha=0.6).detect(image, backend.describe(image), queries),
                MaskDetector(ClassicalSegmenter(), alpha=0.6).detect(
                    image, backend.describe(image), queries)):
        assert len(det) == 0


def test_empty_frames_give_no_detections(scene, backend, click_specs, detector) -> None:
    ref, _ = scene()
    queries = encode_queries(click_specs, ref, backend)
    for image in (scene(car_x=None)[0], np.zeros((240, 320, 3), np.uint8),
                  np.full((240, 320, 3), 255, np.uint8)):
        det = detector.detect(image, backend.describe(image), queries)
        assert len(det) == 0
        assert det.masks.shape == (0, 240, 320) and det.boxes.shape == (0, 4)


def test_two_instances_two_detections(scene, backend, click_specs, detector) -> None:
    ref, _ = scene()
    queries = encode_queries(click_specs, ref, backend)
    twin = Blob("twin", (200, 40, 40), (260.0, 200.0), (24.0, 12.0), 40.0)
    image, masks = scene(car_x=80.0, car_y=60.0, extra=(twin,))
    det = detector.detect(image, backend.describe(image), queries)
    assert len(det) == 2
    ious = sorted(max(mask_iou(m, masks[k]) for m in det.masks) for k in ("car", "twin"))
    assert ious[0] >= 0.7
    assert np.all(np.diff(det.scores) <= 0)  # best first


@pytest.mark.parametrize(("min_area", "expected"), [(20, 1), (200, 1), (400, 0)])
def test_min_area(scene, backend, click_specs, min_area: int, expected: int) -> None:
    ref, masks = scene()
    assert 250 < masks["car"].sum() < 400  # 24 x 12 pixels
    queries = encode_queries(click_specs, ref, backend)
    det = PixelDetector(alpha=0.5, min_area_px=min_area).detect(ref, backend.describe(ref),
                                                               queries)
    assert len(det) == expected


def test_all_labels_returns_environment_regions(scene, backend, click_specs) -> None:
    ref, masks = scene()
    queries = encode_queries(click_specs, ref, backend)
    det = PixelDetector(alpha=0.5, all_labels=True).detect(ref, backend.describe(ref), queries)
    names = {det.label_names[k] for k in det.labels}
    assert names == {"target", "ground", "tunnel"}
    tunnel = det.with_label("tunnel")
    assert mask_iou(tunnel.masks[0], masks["tunnel"]) > 0.85


def test_input_mismatches_are_errors(scene, backend) -> None:
    image, _ = scene()
    dmap = backend.describe(image)
    queries = QuerySet.single(np.ones(8, dtype=np.float32))
    with pytest.raises(ValueError, match="dimensions"):
        PixelDetector().detect(image, dmap, queries)
    with pytest.raises(ValueError, match="describe this image"):
        PixelDetector().detect(image[:100], dmap, QuerySet.single(dmap.features[0, 0]))
    with pytest.raises(ValueError, match="alpha"):
        PixelDetector(alpha=2.0)
    with pytest.raises(ValueError, match="min_area_px"):
        MaskDetector(ClassicalSegmenter(), min_area_px=0)
