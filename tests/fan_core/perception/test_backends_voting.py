"""Majority voting and K-means mask classifiers on descriptor maps with known answers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fan_core.perception.descriptors.base import DescriptorMap, normalize
from fan_core.perception.detection.mask_level import MaskDetector
from fan_core.perception.detection.voting import KMeansDetector, MajorityVotingDetector, kmeans
from fan_core.perception.query import QuerySet
from fan_core.perception.segmentation.base import Segmenter
from fan_core.types import BoolArray, FloatArray, ImageU8

E = np.eye(6, dtype=np.float32)
A = E[0]
B1 = normalize(E[1] + 0.3 * E[2])
B2 = normalize(E[1] - 0.3 * E[2])
GROUND = E[3]
COS_B = float(B1 @ E[1])  # 0.958


class FixedMasks(Segmenter):
    """Test double: always the same candidate masks."""

    name = "fixed"

    def __init__(self, masks: BoolArray) -> None:
        self.masks = masks

    def segment(self, image: ImageU8) -> BoolArray:
        return self.masks.copy()

    def segment_prompt(self, image: ImageU8, point: tuple[float, float] | None = None,
                       box: FloatArray | None = None) -> BoolArray:
        return self.masks[0]


def _scene() -> tuple[ImageU8, DescriptorMap, BoolArray, QuerySet]:
    """A 20 x 20 frame on a 10 x 10 grid (2 x 2 pixels per cell).

    Mask 0 covers grid rows 0-3 (40 cells): 22 cells A (55 %), 9 cells B1 and 9 cells B2
    (22.5 % each; both are closest to query 'other'). Mask 1 covers grid rows 6-9: ground.
    """
    feats = np.tile(GROUND, (10, 10, 1))
    region = np.array([A] * 22 + [B1] * 9 + [B2] * 9)
    order = np.random.default_rng(0).permutation(40)  # scattered, not in blocks
    feats[0:4].reshape(40, 6)[:] = region[order]
    dmap = DescriptorMap(feats.astype(np.float32), (20, 20))
    masks = np.zeros((2, 20, 20), dtype=bool)
    masks[0, 0:8] = True
    masks[1, 12:20] = True
    queries = QuerySet(("target", "other", "ground"), np.stack([E[0], E[1], E[3]]), "target")
    return np.zeros((20, 20, 3), dtype=np.uint8), dmap, masks, queries


def test_majority_voting_follows_the_pixel_majority() -> None:
    image, dmap, masks, queries = _scene()
    det = MajorityVotingDetector(FixedMasks(masks), alpha=0.5, min_area_px=1).detect(
        image, dmap, queries)
    assert len(det) == 1
    assert det.label_names[det.labels[0]] == "target"
    assert det.scores[0] == pytest.approx(0.55, abs=1e-6)  # mean cosine with 'target'
    assert det.extras["vote_share"][0] == pytest.approx(0.55, abs=1e-6)
    np.testing.assert_array_equal(det.masks[0], masks[0])
    np.testing.assert_array_equal(det.boxes[0], [0, 0, 20, 8])


def test_kmeans_representatives_outvote_the_largest_cluster() -> None:
    """K = 3 finds A, B1, B2: two of three representatives say 'other', although most
    pixels are A. This is where K-means and majority voting disagree."""
    image, dmap, masks, queries = _scene()
    det = KMeansDetector(FixedMasks(masks), alpha=0.5, min_area_px=1, k=3,
                         all_labels=True).detect(image, dmap, queries)
    names = [det.label_names[lab] for lab in det.labels]
    assert sorted(names) == ["ground", "other"]
    other = names.index("other")
    np.testing.assert_array_equal(det.masks[other], masks[0])
    assert det.scores[other] == pytest.approx(COS_B, abs=1e-5)
    assert det.extras["vote_share"][other] == pytest.approx(2 / 3)
    assert det.scores[names.index("ground")] == pytest.approx(1.0, abs=1e-6)
    target_only = KMeansDetector(FixedMasks(masks), alpha=0.5, min_area_px=1, k=3)
    assert len(target_only.detect(image, dmap, queries)) == 0


def test_kmeans_tie_goes_to_the_label_covering_more_pixels() -> None:
    image, dmap, masks, queries = _scene()
    det = KMeansDetector(FixedMasks(masks[:1]), alpha=0.5, min_area_px=1, k=2).detect(
        image, dmap, queries)
    # representatives: A (22 cells) -> target, mean of B1, B2 (18 cells) -> other
    assert len(det) == 1 and det.label_names[det.labels[0]] == "target"
    assert det.extras["vote_share"][0] == pytest.approx(0.5)
    assert det.scores[0] == pytest.approx(1.0, abs=1e-5)


def test_mean_pooling_baseline_on_the_same_mask() -> None:
    """SAM+DINO's mean pooling labels mask 0 'target' with cos 0.55 / |mean| = 0.787."""
    image, dmap, masks, queries = _scene()
    det = MaskDetector(FixedMasks(masks), alpha=0.5, min_area_px=1).detect(image, dmap, queries)
    mean = 0.55 * A + 0.225 * B1 + 0.225 * B2
    assert len(det) == 1
    assert det.scores[0] == pytest.approx(float(normalize(mean) @ A), abs=1e-5)


def test_alpha_drops_masks_below_threshold() -> None:
    image, dmap, masks, queries = _scene()
    det = MajorityVotingDetector(FixedMasks(masks), alpha=0.6, min_area_px=1,
                                 all_labels=True).detect(image, dmap, queries)
    assert [det.label_names[lab] for lab in det.labels] == ["ground"]  # 0.55 < 0.6


def test_min_area_and_empty_input() -> None:
    image, dmap, masks, queries = _scene()
    big = MajorityVotingDetector(FixedMasks(masks), alpha=0.5, min_area_px=161)
    assert len(big.detect(image, dmap, queries)) == 0  # masks have 160 pixels
    none = KMeansDetector(FixedMasks(np.zeros((0, 20, 20), dtype=bool)), alpha=0.5)
    out = none.detect(image, dmap, queries)
    assert len(out) == 0 and out.masks.shape == (0, 20, 20)


def test_mask_smaller_than_a_cell_still_votes() -> None:
    image, dmap, _, queries = _scene()
    tiny = np.zeros((1, 20, 20), dtype=bool)
    tiny[0, 19, 19] = True  # one pixel of a ground cell
    det = MajorityVotingDetector(FixedMasks(tiny), alpha=0.5, min_area_px=1,
                                 all_labels=True).detect(image, dmap, queries)
    assert len(det) == 1 and det.label_names[det.labels[0]] == "ground"


def test_wrong_mask_size_is_a_clear_error() -> None:
    image, dmap, _, queries = _scene()
    det = MajorityVotingDetector(FixedMasks(np.ones((1, 10, 10), dtype=bool)), min_area_px=1)
    with pytest.raises(ValueError, match="masks must have the frame's size"):
        det.detect(image, dmap, queries)


def test_options_are_validated() -> None:
    seg = FixedMasks(np.zeros((0, 4, 4), dtype=bool))
    with pytest.raises(ValueError, match="alpha"):
        MajorityVotingDetector(seg, alpha=1.5)
    with pytest.raises(ValueError, match="K > 1"):
        KMeansDetector(seg, k=1)


def test_weighted_kmeans_known_centres() -> None:
    pts = np.array([[0, 0], [0, 2], [10, 0], [10, 2], [10, 4]], dtype=np.float32)
    w = np.array([1, 3, 1, 1, 2], dtype=np.float32)
    centres, sizes = kmeans(pts, w, 2, 20, seed=0)
    order = np.argsort(centres[:, 0])
    np.testing.assert_allclose(centres[order], [[0, 1.5], [10, 2.5]], atol=1e-6)
    np.testing.assert_allclose(sizes[order], [4, 4])
    single, size = kmeans(np.ones((4, 3), np.float32), np.ones(4, np.float32), 3, 5, 0)
    assert single.shape == (1, 3) and size.tolist() == [4.0]  # k capped at distinct points


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from fan_testing.random_checkpoints import write_random_checkpoint

    root = tmp_path_factory.mktemp("voting")
    return {k: write_random_checkpoint(k, root / k) for k in ("dino", "sam")}


@pytest.mark.parametrize("cls", [MajorityVotingDetector, KMeansDetector])
def test_with_tiny_sam_and_dino(
    ckpt: dict[str, Path], cls: type, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The whole SAM+DINO-style path with real (tiny, random) models: each returned mask
    is one of SAM's, scores are cosines at or above alpha."""
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    from fan_core.perception.descriptors.dino import DinoBackend
    from fan_core.perception.segmentation.sam import SamSegmenter

    image = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    sam = SamSegmenter(ckpt["sam"], points_per_side=4, pred_iou_thresh=-1e9,
                       stability_score_thresh=0.0)
    dino = DinoBackend(ckpt["dino"], load_size=None)
    dmap = dino.describe(image)
    candidates = sam.segment(image)
    queries = QuerySet.single(dmap.pool(candidates[0]))
    det = cls(sam, alpha=-1.0, min_area_px=1).detect(image, dmap, queries)
    assert 1 <= len(det) <= len(candidates)
    assert det.masks.shape[1:] == (48, 64) and det.masks.dtype == bool
    for m in det.masks:
        assert any(np.array_equal(m, c) for c in candidates)
    assert np.all(det.scores >= -1.0) and np.all(det.scores <= 1.0 + 1e-5)


@pytest.mark.parametrize("cls", [MaskDetector, MajorityVotingDetector, KMeansDetector])
def test_many_masks_on_dinos_grid(cls: type) -> None:
    """DINO's 55 x 73 grid for a 320x240 frame is a non-integer downscale; area resampling
    of more than 4 masks at once must still work (OpenCV limits it to 4 channels)."""
    rng = np.random.default_rng(0)
    dmap = DescriptorMap(normalize(rng.normal(size=(55, 73, 6)).astype(np.float32)), (240, 320))
    masks = np.zeros((9, 240, 320), dtype=bool)
    for i in range(9):
        r, c = rng.integers(0, 200), rng.integers(0, 280)
        masks[i, r : r + 40, c : c + 40] = True
    queries = QuerySet(("target", "other"), np.stack([E[0], E[1]]), "target")
    det = cls(FixedMasks(masks), alpha=-1.0, min_area_px=1, all_labels=True).detect(
        np.zeros((240, 320, 3), dtype=np.uint8), dmap, queries)
    assert len(det) == 9
