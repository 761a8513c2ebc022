"""SAM automatic and prompted masks from a tiny random checkpoint, through the real loader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from fan_core.perception.segmentation.sam import (
    SamSegmenter,
    box_nms,
    masks_to_boxes,
    stability_score,
)
from fan_testing.random_checkpoints import write_random_checkpoint


@pytest.fixture(autouse=True)
def _offline(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_random_checkpoint("sam", tmp_path_factory.mktemp("sam") / "sam")


def _open(ckpt: Path, **kw: object) -> SamSegmenter:
    """Random weights rarely pass SAM's quality filters; tests that need masks relax them."""
    return SamSegmenter(ckpt, pred_iou_thresh=-1e9, stability_score_thresh=0.0, **kw)  # type: ignore[arg-type]


def _image(h: int = 60, w: int = 80, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def _pil_processor(side: int = 128):  # type: ignore[no-untyped-def]
    from transformers import SamProcessor
    from transformers.models.sam.image_processing_pil_sam import SamImageProcessorPil

    ip = SamImageProcessorPil(size={"longest_edge": side}, pad_size={"height": side, "width": side})
    return SamProcessor(image_processor=ip)


def test_paper_defaults(ckpt: Path) -> None:
    sam = SamSegmenter(ckpt)
    assert sam.points_per_side == 16
    grid = sam.point_grid(240, 320)
    assert grid.shape == (256, 2)
    assert grid[0] == pytest.approx((10.0, 7.5)) and grid[-1] == pytest.approx((310.0, 232.5))
    thresholds = (sam.pred_iou_thresh, sam.stability_score_thresh, sam.box_nms_thresh)
    assert thresholds == (0.88, 0.95, 0.7)


def test_preprocessing_matches_sam_processor(ckpt: Path) -> None:
    sam = SamSegmenter(ckpt)
    proc = _pil_processor()
    exact = _image(96, 128)  # longest side already 128: normalisation and padding only
    ref = proc(images=exact, return_tensors="pt")["pixel_values"]
    torch.testing.assert_close(sam.preprocess(exact), ref, atol=1e-5, rtol=0)
    resized = _image(60, 80)  # upscaled to 96 x 128: interpolation differs slightly
    out = proc(images=resized, return_tensors="pt")
    assert tuple(out["reshaped_input_sizes"][0].tolist()) == sam.resized_size(60, 80) == (96, 128)
    assert float((sam.preprocess(resized) - out["pixel_values"]).abs().mean()) < 0.05


def test_prompt_coordinates_match_sam_processor(ckpt: Path) -> None:
    sam = SamSegmenter(ckpt)
    proc = _pil_processor()
    image = _image(60, 80)
    out = proc(images=image, input_points=[[[[40.0, 30.0]]]], input_boxes=[[[10, 5, 70, 50]]],
               return_tensors="pt")
    scale = sam._scale(60, 80)
    np.testing.assert_allclose(out["input_points"][0, 0, 0].numpy(), np.array([40.0, 30.0]) * scale)
    np.testing.assert_allclose(out["input_boxes"][0, 0].numpy(),
                               np.array([10, 5, 70, 50]) * np.tile(scale, 2))


def test_mask_upscaling_matches_sam_processor(ckpt: Path) -> None:
    sam = SamSegmenter(ckpt)
    proc = _pil_processor()
    logits = torch.randn(1, 3, 32, 32) * 4  # tiny SAM: 32 x 32 low-res masks for 128 x 128
    ref = proc.post_process_masks(logits[None], [[60, 80]], [[96, 128]], binarize=True)[0][0]
    got = sam._upscale(logits[0], (96, 128), (60, 80)) > 0
    inter = (got & ref.bool()).sum().item()
    union = (got | ref.bool()).sum().item()
    assert inter / union > 0.97


def test_automatic_masks(ckpt: Path) -> None:
    sam = _open(ckpt)
    masks = sam.segment(_image())
    assert masks.dtype == bool and masks.ndim == 3 and masks.shape[1:] == (60, 80)
    assert 1 <= len(masks) <= 3 * 256
    assert masks.reshape(len(masks), -1).any(axis=1).all()
    boxes = masks_to_boxes(masks)
    for i in range(len(boxes)):  # NMS left no two boxes overlapping beyond 0.7
        for j in range(i + 1, len(boxes)):
            assert _box_iou(boxes[i], boxes[j]) <= 0.7 + 1e-9


def test_quality_filters_apply(ckpt: Path) -> None:
    strict = SamSegmenter(ckpt, pred_iou_thresh=1e9)
    assert strict.segment(_image()).shape == (0, 60, 80)
    loose = _open(ckpt, box_nms_thresh=1.0, points_per_side=2)
    assert len(loose.segment(_image())) == 2 * 2 * 3  # nothing filtered: 3 masks per point


def test_prompted_masks(ckpt: Path) -> None:
    sam = SamSegmenter(ckpt)
    image = _image()
    click = sam.segment_prompt(image, point=(40.0, 30.0))
    assert click.shape == (60, 80) and click.dtype == bool
    box = sam.segment_prompt(image, box=np.array([10.0, 5.0, 70.0, 50.0]))
    both = sam.segment_prompt(image, point=(40.0, 30.0), box=np.array([10.0, 5.0, 70.0, 50.0]))
    assert box.shape == both.shape == (60, 80)
    with pytest.raises(ValueError, match="needs a point"):
        sam.segment_prompt(image)
    with pytest.raises(ValueError, match="x1 > x0"):
        sam.segment_prompt(image, box=np.array([50.0, 5.0, 10.0, 50.0]))


def test_image_embeddings_are_reused_for_the_same_frame(ckpt: Path) -> None:
    sam = _open(ckpt, points_per_side=4)
    calls = []
    forward = sam._encoder.forward
    sam._encoder.forward = lambda x: calls.append(1) or forward(x)  # type: ignore[method-assign]
    image = _image()
    first = sam.segment(image)
    sam.segment_prompt(image, point=(10.0, 10.0))
    np.testing.assert_array_equal(sam.segment(image.copy()), first)
    assert len(calls) == 1
    sam.segment(_image(seed=1))
    assert len(calls) == 2


def test_trace_and_half_precision(ckpt: Path) -> None:
    image = _image()
    ref = _open(ckpt, points_per_side=4).segment(image)
    traced = _open(ckpt, points_per_side=4, accelerate="trace").segment(image)
    np.testing.assert_array_equal(traced, ref)
    half = _open(ckpt, points_per_side=4, dtype="bfloat16").segment(image)
    assert half.dtype == bool and half.shape[1:] == (60, 80) and len(half) >= 1


def _box_iou(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union else 0.0


def test_stability_score_known_values() -> None:
    logits = torch.tensor([[[3.0, 0.5, -0.5, -3.0]], [[2.0, 2.0, 2.0, 2.0]]])
    # mask 0: > +1 -> 1 pixel, > -1 -> 3 pixels; mask 1: 4 / 4
    torch.testing.assert_close(stability_score(logits, 1.0), torch.tensor([1 / 3, 1.0]))


def test_box_nms_known_answer() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 1, 10, 10], [20, 20, 30, 30], [0, 0, 10, 5]], float)
    scores = np.array([0.9, 0.95, 0.5, 0.8])
    # box 1 (best) suppresses box 0 (IoU 81/100); box 3 overlaps box 1 by 36/95: kept
    assert box_nms(boxes, scores, 0.7).tolist() == [1, 3, 2]


def test_masks_to_boxes_pixel_edges() -> None:
    masks = np.zeros((2, 5, 6), dtype=bool)
    masks[0, 1:3, 2:5] = True
    assert masks_to_boxes(masks).tolist() == [[2, 1, 5, 3], [0, 0, 0, 0]]
