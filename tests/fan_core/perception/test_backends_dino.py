"""DINO / DINOv2 descriptors from tiny random checkpoints, through the real loader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from fan_core.config import QuerySpec
from fan_core.perception.descriptors.dino import DinoBackend, last_key_projection
from fan_core.perception.detection.pixel import PixelDetector
from fan_core.perception.query import encode_queries
from fan_testing.random_checkpoints import write_random_checkpoint


@pytest.fixture(autouse=True)
def _offline(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("dino")
    return {k: write_random_checkpoint(k, root / k) for k in ("dino", "dinov2")}


def _image(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def _two_tone(h: int = 240, w: int = 320) -> np.ndarray:
    """A red square on a smooth grey background: descriptors of the two differ."""
    img = np.full((h, w, 3), 120, dtype=np.uint8)
    img[60:140, 100:200] = (220, 30, 30)
    return img


def test_paper_geometry_stride_4_and_224_short_side(ckpt: dict[str, Path]) -> None:
    dino = DinoBackend(ckpt["dino"])
    assert (dino.patch_size, dino.stride, dino.load_size) == (8, 4, 224)
    assert dino._model.embeddings.patch_embeddings.projection.stride == (4, 4)
    assert dino.input_size(240, 320) == (224, 298)
    dmap = dino.describe(_image(240, 320))
    # 1 + (224 - 8) / 4 = 55 rows, 1 + (298 - 8) // 4 = 73 columns
    assert dmap.grid_size == (55, 73) == dino.grid_size(240, 320)
    assert dmap.image_size == (240, 320)
    assert dmap.dim == dino.dim == 32
    assert dmap.features.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(dmap.features, axis=2), 1.0, atol=1e-5)
    up = dmap.upsampled()
    assert up.shape == (240, 320, 32)
    np.testing.assert_allclose(np.linalg.norm(up, axis=2), 1.0, atol=1e-4)


def test_portrait_frames_keep_the_short_side(ckpt: dict[str, Path]) -> None:
    dino = DinoBackend(ckpt["dino"])
    assert dino.input_size(320, 240) == (298, 224)
    assert dino.describe(_image(320, 240)).grid_size == (73, 55)


def test_descriptor_is_the_key_of_the_last_block(ckpt: dict[str, Path]) -> None:
    """The backend's output equals the last layer's key projection of its normed input,
    computed from the model's own hidden states."""
    dino = DinoBackend(ckpt["dino"], load_size=None)
    image = _image(48, 64)
    got = dino.describe(image).features  # normalised
    model = dino._model
    pixels = dino._preprocess(image)
    with torch.inference_mode():
        out = model(pixel_values=pixels, interpolate_pos_encoding=True, output_hidden_states=True)
        before_last = out.hidden_states[-2]
        last = model.layers[-1]
        keys = last_key_projection(model)(last.layernorm_before(before_last))[0, 1:]
    expected = keys.numpy().reshape(got.shape)
    expected /= np.linalg.norm(expected, axis=2, keepdims=True)
    np.testing.assert_allclose(got, expected, atol=1e-5)


def test_stride_equal_to_patch_reproduces_the_unmodified_model(
    ckpt: dict[str, Path],
) -> None:
    """At the checkpoint's own resolution and stride 8, the overlapping-patch machinery
    (stride change, position interpolation) must be the identity."""
    dino = DinoBackend(ckpt["dino"], stride=8, load_size=None)
    from transformers import ViTModel

    plain = ViTModel.from_pretrained(str(ckpt["dino"]), add_pooling_layer=False).eval()
    image = _image(32, 32)  # the tiny checkpoint's image_size
    got = dino.describe(image).features
    captured = []
    hook = last_key_projection(plain).register_forward_hook(lambda m, i, o: captured.append(o))
    with torch.inference_mode():
        plain(pixel_values=dino._preprocess(image))
    hook.remove()
    ref = captured[0][0, 1:].numpy().reshape(got.shape)
    ref /= np.linalg.norm(ref, axis=2, keepdims=True)
    np.testing.assert_allclose(got, ref, atol=1e-5)


def test_stride_4_interpolates_position_embeddings(ckpt: dict[str, Path]) -> None:
    dino = DinoBackend(ckpt["dino"], load_size=None)
    emb = dino._model.embeddings
    tokens = torch.zeros(1, 1 + 7 * 7, 32)
    pos = emb.interpolate_pos_encoding(tokens, 32, 32)  # 1 + (32 - 8) / 4 = 7 per side
    assert pos.shape == (1, 50, 32)
    torch.testing.assert_close(pos[:, 0], emb.position_embeddings[:, 0])
    # the corners of the denser grid keep the corner embeddings' character
    orig = emb.position_embeddings[0, 1:].reshape(4, 4, 32)
    dense = pos[0, 1:].reshape(7, 7, 32)
    cos = torch.nn.functional.cosine_similarity(dense[0, 0], orig[0, 0], dim=0)
    assert float(cos) > 0.9


def test_half_precision_and_tracing_agree_with_float32(ckpt: dict[str, Path]) -> None:
    image = _image(60, 80)
    ref = DinoBackend(ckpt["dino"]).describe(image).features
    traced = DinoBackend(ckpt["dino"], accelerate="trace")
    np.testing.assert_allclose(traced.describe(image).features, ref, atol=1e-5)
    assert len(traced._compiled) == 1
    traced.describe(_image(60, 80, seed=1))
    assert len(traced._compiled) == 1  # same size: the traced graph is reused
    for dtype in ("bfloat16", "float16"):
        half = DinoBackend(ckpt["dino"], dtype=dtype)
        assert next(half._model.parameters()).dtype == getattr(torch, dtype)
        feats = half.describe(image).features
        assert feats.dtype == np.float32
        cos = (feats * ref).sum(axis=2)
        assert cos.mean() > 0.99, dtype


def test_dinov2_option(ckpt: dict[str, Path]) -> None:
    dino = DinoBackend(ckpt["dinov2"], variant="dinov2")
    assert (dino.name, dino.patch_size, dino.stride) == ("dinov2", 14, 7)
    dmap = dino.describe(_image(240, 320))
    # 1 + (224 - 14) / 7 = 31, 1 + (298 - 14) // 7 = 41
    assert dmap.grid_size == (31, 41)
    np.testing.assert_allclose(np.linalg.norm(dmap.features, axis=2), 1.0, atol=1e-5)


def test_dinov2_checkpoint_is_not_a_dino_checkpoint(ckpt: dict[str, Path]) -> None:
    from fan_core.perception.checkpoints import CheckpointError

    with pytest.raises(CheckpointError, match="'dinov2' model; expected model_type 'vit'"):
        DinoBackend(ckpt["dinov2"])


def test_rejects_non_rgb_input(ckpt: dict[str, Path]) -> None:
    dino = DinoBackend(ckpt["dino"])
    with pytest.raises(ValueError, match="RGB uint8"):
        dino.describe(np.zeros((20, 20), dtype=np.uint8))
    with pytest.raises(ValueError, match="RGB uint8"):
        dino.describe(np.zeros((20, 20, 3), dtype=np.float32))


def test_dino_solo_through_the_pixel_detector(ckpt: dict[str, Path]) -> None:
    """DINO-SOLO: a click query on the frame, then per-pixel cosine + components. Even
    with random weights the clicked object's own cells match its query."""
    dino = DinoBackend(ckpt["dino"])
    image = _two_tone()
    specs = [QuerySpec(label="target", kind="click", pixel=(150.0, 100.0)),
             QuerySpec(label="ground", kind="click", pixel=(20.0, 220.0))]
    queries = encode_queries(specs, image, dino)
    assert queries.vectors.shape == (2, 32)
    det = PixelDetector(alpha=0.5).detect(image, dino.describe(image), queries)
    assert len(det) >= 1
    assert det.masks.shape[1:] == (240, 320) and det.masks.dtype == bool
    assert det.label_names == ("target", "ground")
    best = det.masks[0]
    assert best[100, 150]  # the clicked pixel is in the best target detection
    assert not best[220, 20]


@pytest.mark.slow
def test_torch_compile_agrees_with_eager(ckpt: dict[str, Path]) -> None:
    """torch.compile takes tens of seconds even for the tiny model on the CPU: slow suite."""
    image = _image(60, 80)
    ref = DinoBackend(ckpt["dino"]).describe(image).features
    compiled = DinoBackend(ckpt["dino"], accelerate="compile").describe(image).features
    np.testing.assert_allclose(compiled, ref, atol=1e-4)
