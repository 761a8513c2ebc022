"""Splitting a look-alike off the target's mask (split.py): two same-coloured cars that
touch are one mask; the target's last shape, placed near the prediction, takes its part."""

from __future__ import annotations

import numpy as np
import pytest

from fan_core.perception.split import Template, split_merged
from fan_testing.synthetic import Blob, blob_mask

H, W = 240, 320


def _car(u: float, v: float, angle: float = 0.0, scale: int = 1) -> np.ndarray:
    b = Blob("car", (200, 40, 40), (u * scale, v * scale), (24.0 * scale, 12.0 * scale),
             angle)
    return blob_mask(b, H * scale, W * scale)


def _centroid(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean() + 0.5, ys.mean() + 0.5])


# The twin relative to the car at (160, 120): alongside, nose to tail, across its path
# (a T), and askew at a corner.
TWINS = {"alongside": (163.0, 133.0, 0.0), "nose_to_tail": (185.0, 121.0, 0.0),
         "across": (160.0, 138.0, 90.0), "askew": (176.0, 131.0, 35.0)}


@pytest.mark.parametrize("scale", [1, 2, 4])  # 320x240 to 1280x960
@pytest.mark.parametrize("twin", list(TWINS))
def test_the_split_keeps_the_targets_part(scale: int, twin: str) -> None:
    """The template is last frame's mask (the car 2 px behind, turned 6 degrees) and the
    prediction is 0.2 car sizes off: the part kept has its centroid within 0.5 px (at
    320x240; scaled) of the car's, at most 3 % of it on the twin and 6 % of the rest on
    the car (the turned shape fits the car only so well). The merged mask's
    centroid lies 6-13 px off."""
    car = _car(160.0, 120.0, 0.0, scale)
    u, v, a = TWINS[twin]
    other = _car(u, v, a, scale) & ~car
    merged = car | other
    template = Template.of(_car(158.0, 120.0, -6.0, scale))
    assert template is not None
    size = float(np.sqrt(car.sum()))
    predicted = (160.0 * scale + 0.15 * size, 120.0 * scale - 0.12 * size)
    split = split_merged(merged, template, predicted, 0.5 * size)
    assert split is not None
    truth = _centroid(car)
    assert np.linalg.norm(_centroid(merged) - truth) > 6.0 * scale
    assert np.linalg.norm(_centroid(split.target) - truth) < 0.5 * scale
    assert (split.target & other).sum() <= 0.03 * split.target.sum()
    assert (split.rest & car).sum() <= 0.06 * split.rest.sum()


def test_a_mask_that_only_grew_is_not_split() -> None:
    """Seen larger (closer, or its sides from a tilted camera), nothing of the mask lies
    a look-alike's size beyond the placed shape: no split."""
    import cv2
    car = _car(160.0, 120.0)
    grown = cv2.dilate(car.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert grown.sum() > 1.4 * car.sum()
    template = Template.of(car)
    assert template is not None
    assert split_merged(grown, template, (160.0, 120.0), 7.0) is None


def test_the_shape_is_placed_only_near_the_prediction() -> None:
    """Predicted beyond the search radius from any placement on the mask: no split (the
    tracker then takes it for a jump, not for the target)."""
    car = _car(160.0, 120.0)
    template = Template.of(car)
    assert template is not None
    assert split_merged(car | _car(163.0, 133.0), template, (60.0, 40.0), 7.0) is None
