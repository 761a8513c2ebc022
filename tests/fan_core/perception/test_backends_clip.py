"""CLIP text / crop / dense descriptors from a tiny random checkpoint, and SAM+CLIP."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from fan_core.config import QuerySpec
from fan_core.perception.checkpoints import CheckpointError
from fan_core.perception.descriptors.clip import CLIP_MEAN, CLIP_STD, ClipBackend
from fan_core.perception.detection.mask_level import MaskDetector
from fan_core.perception.query import QuerySet, encode_queries
from fan_core.perception.segmentation.base import Segmenter
from fan_core.perception.segmentation.sam import SamSegmenter
from fan_core.types import BoolArray, FloatArray, ImageU8
from fan_testing.random_checkpoints import write_random_checkpoint


@pytest.fixture(autouse=True)
def _offline(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("clip")
    return {k: write_random_checkpoint(k, root / k) for k in ("clip", "sam")}


@pytest.fixture(scope="module")
def clip(ckpt: dict[str, Path]) -> ClipBackend:
    return ClipBackend(ckpt["clip"])


class FixedMasks(Segmenter):
    """Test double: always the same candidate masks."""

    name = "fixed"

    def __init__(self, masks: BoolArray) -> None:
        self.masks = masks
        self.calls = 0

    def segment(self, image: ImageU8) -> BoolArray:
        self.calls += 1
        return self.masks.copy()

    def segment_prompt(self, image: ImageU8, point: tuple[float, float] | None = None,
                       box: FloatArray | None = None) -> BoolArray:
        u, v = point if point is not None else ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
        hit = [m for m in self.masks if m[int(v), int(u)]]
        return hit[0] if hit else np.zeros(self.masks.shape[1:], dtype=bool)


def _scene() -> tuple[ImageU8, BoolArray]:
    """Two separate coloured objects on a textured background, and their masks."""
    rng = np.random.default_rng(3)
    img = rng.integers(60, 120, (120, 160, 3), dtype=np.uint8)
    masks = np.zeros((2, 120, 160), dtype=bool)
    masks[0, 20:60, 20:60] = True
    masks[1, 70:110, 90:150] = True
    img[masks[0]] = (230, 40, 40)
    img[masks[1]] = (30, 60, 230)
    return img, masks


def test_text_embeddings_are_clips_projected_text_features(clip: ClipBackend) -> None:
    vec = clip.describe_text("a red car")
    assert vec.shape == (clip.dim,) == (16,) and vec.dtype == np.float32
    assert np.linalg.norm(vec) == pytest.approx(1.0, abs=1e-5)
    tokens = clip._tokenizer(["a red car"], return_tensors="pt")
    with torch.inference_mode():
        out = clip._model.get_text_features(**tokens)
    ref = (out if isinstance(out, torch.Tensor) else out.pooler_output)[0].numpy()
    np.testing.assert_allclose(vec, ref / np.linalg.norm(ref), atol=1e-5)
    assert clip.supports_text
    assert float(vec @ clip.describe_text("the ground")) < 0.999
    with pytest.raises(ValueError, match="empty"):
        clip.describe_text("  ")


def test_crop_embedding_matches_the_image_tower_on_a_hand_made_crop(
    ckpt: dict[str, Path],
) -> None:
    clip = ClipBackend(ckpt["clip"], crop_padding=0.0)
    image, _ = _scene()
    got = clip.describe_crops(image, np.array([[20.0, 20.0, 60.0, 60.0]]))
    crop = cv2.resize(image[20:60, 20:60], (64, 64), interpolation=cv2.INTER_CUBIC)
    x = torch.from_numpy(crop).permute(2, 0, 1)[None].float() / 255.0
    x = (x - torch.tensor(CLIP_MEAN).view(1, 3, 1, 1)) / torch.tensor(CLIP_STD).view(1, 3, 1, 1)
    with torch.inference_mode():
        out = clip._model.get_image_features(pixel_values=x)
    ref = (out if isinstance(out, torch.Tensor) else out.pooler_output)[0].numpy()
    np.testing.assert_allclose(got[0], ref / np.linalg.norm(ref), atol=1e-5)


def test_regions_are_the_crops_of_the_mask_boxes(clip: ClipBackend) -> None:
    image, masks = _scene()
    regions = clip.describe_regions(image, masks)
    assert regions.shape == (2, 16)
    boxes = np.array([[20, 20, 60, 60], [90, 70, 150, 110]], dtype=float)
    np.testing.assert_allclose(regions, clip.describe_crops(image, boxes), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(regions, axis=1), 1.0, atol=1e-5)
    with pytest.raises(ValueError, match="empty"):
        clip.describe_regions(image, np.zeros((1, 120, 160), dtype=bool))


def test_crops_leaving_the_frame_are_padded_not_shifted(clip: ClipBackend) -> None:
    image, _ = _scene()
    crop = clip._square_crop(image, np.array([-10.0, -10.0, 30.0, 30.0]))
    assert crop.shape == (64, 64, 3)
    fill = np.array(clip._fill)
    np.testing.assert_array_equal(crop[0, 0], fill)  # outside the frame: the mean colour


def test_region_map_pools_back_to_each_crop(clip: ClipBackend) -> None:
    image, masks = _scene()
    rmap = clip.region_map(image, masks)
    assert rmap.grid_size == (30, 40) and rmap.image_size == (120, 160)
    assert rmap.features.dtype == np.float32
    regions = clip.describe_regions(image, masks)
    for j in range(2):
        assert float(rmap.pool(masks[j]) @ regions[j]) > 0.999
    assert np.all(rmap.features[0, -1] == 0)  # a cell under no mask


def test_region_map_with_many_masks_and_an_odd_frame(clip: ClipBackend) -> None:
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (122, 161, 3), dtype=np.uint8)  # not a multiple of 4
    masks = np.zeros((7, 122, 161), dtype=bool)
    for i in range(7):
        masks[i, 10 * i : 10 * i + 30, 15 * i : 15 * i + 40] = True
    rmap = clip.region_map(image, masks)
    assert rmap.grid_size == (30, 40)
    regions = clip.describe_regions(image, masks)
    assert float(rmap.pool(masks[6]) @ regions[6]) > 0.9


def test_batching_and_tracing_do_not_change_crops(ckpt: dict[str, Path]) -> None:
    image, _ = _scene()
    boxes = np.array([[0, 0, 40, 40], [10, 10, 90, 50], [50, 60, 160, 120]], dtype=float)
    ref = ClipBackend(ckpt["clip"]).describe_crops(image, boxes)
    traced = ClipBackend(ckpt["clip"], batch_size=2, accelerate="trace")
    np.testing.assert_allclose(traced.describe_crops(image, boxes), ref, atol=1e-5)
    assert traced.describe_crops(image, np.zeros((0, 4))).shape == (0, 16)
    bf16 = ClipBackend(ckpt["clip"], dtype="bfloat16").describe_crops(image, boxes)
    assert bf16.dtype == np.float32 and float((bf16 * ref).sum(axis=1).min()) > 0.98


def test_dense_map_without_segmenter(clip: ClipBackend) -> None:
    image, _ = _scene()
    dmap = clip.describe(image)
    # shorter side 64 (the tower's input): 64 x 85 -> 4 x 5 patches of 16
    assert clip.dense_input_size(120, 160) == (64, 85)
    assert dmap.grid_size == (4, 5) and dmap.dim == 16 and dmap.image_size == (120, 160)
    np.testing.assert_allclose(np.linalg.norm(dmap.features, axis=2), 1.0, atol=1e-5)


def test_sam_clip_labels_each_mask_by_its_crop(ckpt: dict[str, Path]) -> None:
    """SAM+CLIP through MaskDetector: queries are the crop embeddings of the two objects,
    so each mask must get its own label with cosine ~1."""
    image, masks = _scene()
    seg = FixedMasks(masks)
    clip = ClipBackend(ckpt["clip"], segmenter=seg)
    regions = clip.describe_regions(image, masks)
    queries = QuerySet(("target", "other"), regions, "target")
    detector = MaskDetector(seg, alpha=0.9, all_labels=True)
    det = detector.detect(image, clip.describe(image), queries)
    assert len(det) == 2
    by_label = {det.label_names[lab]: i for i, lab in enumerate(det.labels)}
    assert det.masks[by_label["target"]].sum() == masks[0].sum()
    assert det.masks[by_label["other"]].sum() == masks[1].sum()
    assert det.scores.min() > 0.999


def test_text_query_through_encode_queries(ckpt: dict[str, Path]) -> None:
    image, masks = _scene()
    clip = ClipBackend(ckpt["clip"], segmenter=FixedMasks(masks))
    specs = [QuerySpec(label="target", kind="text", text="a red box"),
             QuerySpec(label="ground", kind="text", text="grass")]
    queries = encode_queries(specs, image, clip)
    assert queries.vectors.shape == (2, 16)
    np.testing.assert_allclose(queries.vectors[0], clip.describe_text("a red box"), atol=1e-6)


def test_sam_clip_with_the_tiny_sam(ckpt: dict[str, Path]) -> None:
    """The whole SAM+CLIP path with real (tiny, random) SAM masks: SAM runs once per frame
    although CLIP's crops and the detector both ask for the masks."""
    image, _ = _scene()
    sam = SamSegmenter(ckpt["sam"], points_per_side=4, pred_iou_thresh=-1e9,
                       stability_score_thresh=0.0)
    calls = []
    encoder = sam._encoder.forward
    sam._encoder.forward = lambda x: calls.append(1) or encoder(x)  # type: ignore[method-assign]
    clip = ClipBackend(ckpt["clip"], segmenter=sam)
    queries = QuerySet.single(clip.describe_text("a red box"))
    dmap = clip.describe(image)
    det = MaskDetector(sam, alpha=-1.0, min_area_px=1).detect(image, dmap, queries)
    assert len(calls) == 1
    assert len(det) >= 1 and det.masks.shape[1:] == (120, 160) and det.masks.dtype == bool
    assert np.all(det.scores <= 1.0 + 1e-6) and np.all(np.diff(det.scores) <= 1e-9)


def test_clip_checkpoint_without_tokenizer(ckpt: dict[str, Path], tmp_path: Path) -> None:
    import shutil

    bad = tmp_path / "clip"
    shutil.copytree(ckpt["clip"], bad)
    for f in bad.glob("tokenizer*"):
        f.unlink()
    with pytest.raises(CheckpointError, match="tokenizer"):
        ClipBackend(bad)
