"""CLIP descriptors: text queries, mask-crop descriptors (SAM+CLIP) and a dense map.

The paper's SAM+CLIP is ConceptFusion's ablated, purely local baseline: the box of
each SAM mask is cropped from the frame and encoded by CLIP's image tower, and that
embedding is the descriptor of the mask (`describe_regions`), in the same space as
CLIP's text embeddings (`describe_text`). `region_map` spreads the crop embeddings
back onto the pixels (each pixel: the mean of the masks covering it), which is
ConceptFusion's per-pixel local feature.

Built with a segmenter (SAM, as the factory does for SAM+CLIP), `describe` returns that
region map for the segmenter's masks, on a grid of `region_stride` pixels, so the mask
detector's mean pooling yields each mask's crop embedding. Without one, `describe`
gives a coarse dense map, one descriptor per 32-pixel patch of
the frame resized to a 224-pixel shorter side, with MaskCLIP's value-embedding trick
(the last block's value projection without its attention mixing, then CLIP's final
norm and projection), which keeps patch descriptors comparable with text.

Weights come from a local transformers CLIPModel checkpoint with its tokenizer, see
fan_core.perception.checkpoints and docs/backends.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from fan_core.perception.checkpoints import (
    Accelerate,
    BackendError,
    CheckpointError,
    DTypeName,
    Runtime,
    accelerate,
    channel_tensor,
    check_rgb,
    open_checkpoint,
    quiet_transformers,
)
from fan_core.perception.descriptors.base import (
    DescriptorBackend,
    DescriptorMap,
    F32Array,
    normalize,
)
from fan_core.perception.segmentation.base import Segmenter
from fan_core.types import BoolArray, FloatArray, ImageU8, mask_to_box

DEFAULT_REPO = "openai/clip-vit-base-patch32"
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


class ClipBackend(DescriptorBackend):
    """CLIP image and text towers (ViT-B/32 for the paper).

    crop_padding: each mask box is grown by this fraction of its size before cropping
      (a little context helps CLIP on small objects); the crop is made square, padded
      with the mean colour where it leaves the frame, and resized to the tower's input.
    batch_size: crops encoded per forward pass.
    segmenter: when given, `describe` is the region map of its masks (SAM+CLIP).
    region_stride: grid step in pixels of that region map.
    load_size: shorter side of the frame for the dense map (default: the tower's input).
    """

    name = "clip"

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        *,
        crop_padding: float = 0.1,
        batch_size: int = 32,
        load_size: int | None = None,
        segmenter: Segmenter | None = None,
        region_stride: int = 4,
        device: str = "cpu",
        dtype: DTypeName = "float32",
        accelerate: Accelerate = "none",
        cache_dir: Path | None = None,
    ) -> None:
        if crop_padding < 0 or batch_size < 1 or region_stride < 1:
            raise BackendError(
                f"CLIP options: crop_padding ({crop_padding}) must be >= 0, batch_size "
                f"({batch_size}) and region_stride ({region_stride}) >= 1"
            )
        self.runtime = Runtime(device=device, dtype=dtype, accelerate=accelerate)
        loaded = open_checkpoint(checkpoint, what="CLIP", default_repo=DEFAULT_REPO,
                                 model_types=("clip",), model_class="CLIPModel",
                                 runtime=self.runtime, cache_dir=cache_dir)
        self.checkpoint = loaded.path
        self._model = loaded.model
        self._tokenizer = _load_tokenizer(loaded.path)
        self.input_px = int(self._model.config.vision_config.image_size)
        self.patch_size = int(self._model.config.vision_config.patch_size)
        self.load_size = self.input_px if load_size is None else load_size
        self.crop_padding = crop_padding
        self.batch_size = batch_size
        self.segmenter = segmenter
        self.region_stride = region_stride
        mean, std = loaded.normalization(CLIP_MEAN, CLIP_STD)
        self._mean, self._std = channel_tensor(mean), channel_tensor(std)
        self._fill = tuple(int(round(255 * m)) for m in mean)  # pads to zero after norm
        self._image_tower = _ImageEmbedding(self._model)
        self._dense_tower = _DenseEmbedding(self._model)
        self._compiled: dict[tuple[str, tuple[int, ...]], Any] = {}

    @property
    def dim(self) -> int:
        return int(self._model.config.projection_dim)

    @property
    def supports_text(self) -> bool:
        return True

    def describe_text(self, text: str) -> F32Array:
        if not text.strip():
            raise ValueError("CLIP text query is empty; give a short description, e.g. 'a red car'")
        max_len = int(self._model.config.text_config.max_position_embeddings)
        tokens = self._tokenizer([text], padding=True, truncation=True, max_length=max_len,
                                 return_tensors="pt").to(self.runtime.torch_device())
        with torch.inference_mode():
            out = self._model.get_text_features(
                input_ids=tokens["input_ids"], attention_mask=tokens["attention_mask"]
            )
        return normalize(_pooled(out)[0].float().cpu().numpy())

    def describe(self, image: ImageU8) -> DescriptorMap:
        """The region map of the segmenter's masks if there is a segmenter, else the dense
        map of the whole frame."""
        check_rgb(image, "CLIP")
        if self.segmenter is not None:
            return self.region_map(image, np.asarray(self.segmenter.segment(image), dtype=bool))
        return self.dense_map(image)

    def dense_map(self, image: ImageU8) -> DescriptorMap:
        """Dense, coarse CLIP map of the whole frame (one cell per 32-pixel patch)."""
        check_rgb(image, "CLIP")
        big_h, big_w = image.shape[:2]
        size = self.dense_input_size(big_h, big_w)
        pixels = F.interpolate(_to_tensor(image, self.runtime.torch_device()), size=size,
                               mode="bilinear", align_corners=False, antialias=True)
        pixels = self._normalise(pixels)
        rows, cols = size[0] // self.patch_size, size[1] // self.patch_size
        with torch.inference_mode():
            dense = self._run("dense", self._dense_tower, pixels)
        feats = dense[0].float().reshape(rows, cols, -1).cpu().numpy()
        return DescriptorMap(normalize(feats), (big_h, big_w))

    def dense_input_size(self, height: int, width: int) -> tuple[int, int]:
        scale = self.load_size / min(height, width)
        p = self.patch_size
        return max(p, round(height * scale)), max(p, round(width * scale))

    def describe_crops(self, image: ImageU8, boxes: FloatArray) -> F32Array:
        """(N, d) CLIP image embeddings of the boxes (N, 4) xyxy cropped from `image`."""
        check_rgb(image, "CLIP")
        boxes = np.asarray(boxes, dtype=float).reshape(-1, 4)
        if len(boxes) == 0:
            return np.zeros((0, self.dim), dtype=np.float32)
        crops = np.stack([self._square_crop(image, b) for b in boxes])
        dev = self.runtime.torch_device()
        out = []
        with torch.inference_mode():
            for start in range(0, len(crops), self.batch_size):
                chunk = crops[start : start + self.batch_size]
                n = len(chunk)
                if self.runtime.accelerate != "none" and n < self.batch_size:
                    # pad to a full batch so one compiled graph serves every frame
                    pad = np.zeros((self.batch_size - n, *chunk.shape[1:]), dtype=chunk.dtype)
                    chunk = np.concatenate([chunk, pad])
                batch = torch.from_numpy(chunk).to(dev).permute(0, 3, 1, 2).float()
                pixels = self._normalise(batch)
                out.append(self._run("image", self._image_tower, pixels)[:n].float().cpu())
        return normalize(torch.cat(out).numpy())

    def describe_regions(self, image: ImageU8, masks: BoolArray) -> F32Array:
        """(N, d): the CLIP embedding of each mask's box crop (the paper's SAM+CLIP)."""
        masks = np.asarray(masks, dtype=bool)
        if masks.ndim != 3 or masks.shape[1:] != image.shape[:2]:
            raise ValueError(
                f"describe_regions needs masks (N, H, W) matching the image {image.shape[:2]}, "
                f"got {masks.shape}"
            )
        empty = ~masks.reshape(len(masks), -1).any(axis=1)
        if empty.any():
            raise ValueError(f"describe_regions: masks {np.flatnonzero(empty).tolist()} are empty")
        return self.describe_crops(image, np.array([mask_to_box(m) for m in masks]).reshape(-1, 4))

    def region_map(self, image: ImageU8, masks: BoolArray) -> DescriptorMap:
        """Per-pixel descriptors from the mask crops (ConceptFusion's local features) on a
        grid of `region_stride` pixels: each cell gets the normalised, coverage-weighted
        sum of the embeddings of the masks over it; cells under no mask are zero."""
        check_rgb(image, "CLIP")
        masks = np.asarray(masks, dtype=bool)
        h, w = image.shape[:2]
        rows, cols = max(1, h // self.region_stride), max(1, w // self.region_stride)
        if len(masks) == 0:
            return DescriptorMap(np.zeros((rows, cols, self.dim), dtype=np.float32), (h, w))
        vectors = self.describe_regions(image, masks)
        cover = _area_cover(masks, rows, cols)  # (rows*cols, N)
        feats = cover @ vectors
        return DescriptorMap(normalize(feats.reshape(rows, cols, -1)), (h, w))

    def _square_crop(self, image: ImageU8, box: FloatArray) -> ImageU8:
        """A square crop around the box, mean-padded outside the frame, at the input size."""
        x0, y0, x1, y1 = (float(v) for v in box)
        side = max(x1 - x0, y1 - y0, 1.0) * (1.0 + self.crop_padding)
        cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
        left, top = int(np.floor(cx - side / 2)), int(np.floor(cy - side / 2))
        n = max(1, int(np.ceil(side)))
        h, w = image.shape[:2]
        pad = (max(0, -top), max(0, top + n - h), max(0, -left), max(0, left + n - w))
        crop: Any = image[max(0, top) : min(h, top + n), max(0, left) : min(w, left + n)]
        if any(pad):
            crop = cv2.copyMakeBorder(crop, *pad, cv2.BORDER_CONSTANT, value=self._fill)
        interp = cv2.INTER_AREA if n > self.input_px else cv2.INTER_CUBIC
        return np.asarray(cv2.resize(crop, (self.input_px, self.input_px), interpolation=interp))

    def _normalise(self, x: torch.Tensor) -> torch.Tensor:
        dev = x.device
        x = (x / 255.0 - self._mean.to(dev)) / self._std.to(dev)
        return x.to(self.runtime.torch_dtype())

    def _run(self, kind: str, module: nn.Module, pixels: torch.Tensor) -> torch.Tensor:
        key = (kind, tuple(int(s) for s in pixels.shape))
        fn = self._compiled.get(key)
        if fn is None:
            fn = accelerate(module, pixels, self.runtime.accelerate)
            self._compiled[key] = fn
        return fn(pixels)


class _ImageEmbedding(nn.Module):
    """pixel_values (B, 3, S, S) -> projected CLIP image embeddings (B, d)."""

    model: Any

    def __init__(self, model: Any) -> None:
        super().__init__()
        self.model = model

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        return _pooled(self.model.get_image_features(pixel_values=pixel_values))


class _DenseEmbedding(nn.Module):
    """pixel_values (1, 3, h, w) -> per-patch embeddings (1, T, d), MaskCLIP style: the last
    block's normed input goes through its value and output projections only (no attention
    mixing, no MLP), then CLIP's post-layernorm and visual projection."""

    model: Any
    last: Any
    post_layernorm: Any
    projection: Any

    def __init__(self, model: Any) -> None:
        super().__init__()
        self.model = model
        vision = model.vision_model
        self.last = vision.encoder.layers[-1]
        self.post_layernorm = vision.post_layernorm
        self.projection = model.visual_projection

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        captured: list[torch.Tensor] = []
        hook = self.last.layer_norm1.register_forward_hook(lambda _m, _i, o: captured.append(o))
        try:
            self.model.vision_model(pixel_values=pixel_values, interpolate_pos_encoding=True)
        finally:
            hook.remove()
        attn = self.last.self_attn
        tokens = attn.out_proj(attn.v_proj(captured[-1][:, 1:]))
        return self.projection(self.post_layernorm(tokens))


def _area_cover(masks: BoolArray, rows: int, cols: int) -> F32Array:
    """(rows*cols, N): the fraction of each grid cell each of the (N, H, W) masks covers."""
    out = np.empty((rows * cols, len(masks)), dtype=np.float32)
    for start in range(0, len(masks), 4):  # INTER_AREA at a non-integer scale: <= 4 channels
        chunk = np.moveaxis(masks[start : start + 4].astype(np.float32), 0, -1)
        small = cv2.resize(chunk, (cols, rows), interpolation=cv2.INTER_AREA)
        out[:, start : start + 4] = small.reshape(rows * cols, -1)
    return out


def _pooled(out: Any) -> torch.Tensor:
    """get_*_features returns a tensor (transformers 4) or an output with pooler_output (5)."""
    return out if isinstance(out, torch.Tensor) else out.pooler_output


def _load_tokenizer(path: Path) -> Any:
    from transformers import AutoTokenizer

    has_files = (path / "tokenizer.json").is_file() or all(
        (path / f).is_file() for f in ("vocab.json", "merges.txt"))
    if not has_files:
        # transformers would quietly build an empty-vocabulary tokenizer instead
        raise CheckpointError(
            f"CLIP checkpoint {str(path)!r} has no tokenizer files; expected tokenizer.json "
            "(or vocab.json + merges.txt) beside config.json, as in openai/clip-vit-base-patch32"
        )
    try:
        with quiet_transformers():
            return AutoTokenizer.from_pretrained(str(path), local_files_only=True)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(
            f"CLIP checkpoint {str(path)!r} has no usable tokenizer ({type(exc).__name__}: "
            f"{exc}); expected tokenizer.json (or vocab.json + merges.txt) beside config.json, "
            "as in openai/clip-vit-base-patch32"
        ) from exc


def _to_tensor(image: ImageU8, device: torch.device) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(image)).to(device).permute(2, 0, 1)[None].float()

