"""DINO / DINOv2 dense descriptors: the paper's Desc for click and image queries.

As in Amir et al., "Deep ViT Features as Dense Visual Descriptors" (the reference
implementation the paper uses as is): the descriptor of a patch is the *key* of the
last transformer block (all heads concatenated: 384-d for ViT-S), computed with
overlapping patches. The patch-embedding convolution runs with stride 4 instead of 8,
and the position embeddings are interpolated (bicubic) to the denser grid, so a
224 x 298 input gives a 55 x 73 grid. As in the paper's code, the frame is resized
so its shorter side is `load_size` (224) first; `load_size=None` keeps the frame size
(~19k tokens at 640 x 480: slow). The grid is handed over as a DescriptorMap, which
upsamples to the frame on demand.

Weights come from a local checkpoint (transformers' ViTModel / Dinov2Model layout),
see fan_core.perception.checkpoints and docs/backends.md.
"""

from __future__ import annotations

import math
import types
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from fan_core.perception.checkpoints import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    Accelerate,
    BackendError,
    DTypeName,
    Runtime,
    accelerate,
    channel_tensor,
    check_rgb,
    open_checkpoint,
)
from fan_core.perception.descriptors.base import DescriptorBackend, DescriptorMap, normalize
from fan_core.types import ImageU8

Variant = Literal["dino", "dinov2"]

DEFAULT_REPOS: dict[str, str] = {"dino": "facebook/dino-vits8", "dinov2": "facebook/dinov2-small"}
_MODEL_TYPES: dict[str, tuple[str, ...]] = {"dino": ("vit",), "dinov2": ("dinov2",)}
_MODEL_CLASSES = {"dino": "ViTModel", "dinov2": "Dinov2Model"}  # transformers' classes


class DinoBackend(DescriptorBackend):
    """Key-facet descriptors of the last block of a DINO (ViT-S/8) or DINOv2 model.

    stride: patch-embedding stride in pixels (default: half the patch size, i.e. 4 for
      ViT-S/8 as in the paper, 7 for DINOv2's 14-pixel patches).
    load_size: the shorter image side fed to the ViT (None: the frame's own size).
    """

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        *,
        variant: Variant = "dino",
        stride: int | None = None,
        load_size: int | None = 224,
        device: str = "cpu",
        dtype: DTypeName = "float32",
        accelerate: Accelerate = "none",
        cache_dir: Path | None = None,
    ) -> None:
        if variant not in DEFAULT_REPOS:
            raise BackendError(f"DINO variant {variant!r} unknown; use 'dino' or 'dinov2'")
        self.name = variant
        self.runtime = Runtime(device=device, dtype=dtype, accelerate=accelerate)
        what = "DINO" if variant == "dino" else "DINOv2"
        # DINO's ViTModel without its pooler: the last block's keys are all it needs.
        options = {"add_pooling_layer": False} if variant == "dino" else {}
        loaded = open_checkpoint(checkpoint, what=what, default_repo=DEFAULT_REPOS[variant],
                                 model_types=_MODEL_TYPES[variant],
                                 model_class=_MODEL_CLASSES[variant], runtime=self.runtime,
                                 cache_dir=cache_dir, **options)
        self.checkpoint = loaded.path
        self._model = loaded.model
        self.patch_size = _patch_size(self._model)
        self.stride = stride if stride is not None else max(1, self.patch_size // 2)
        if not 1 <= self.stride <= self.patch_size:
            raise BackendError(
                f"DINO stride {self.stride} must be between 1 and the patch size {self.patch_size}"
            )
        if load_size is not None and load_size < self.patch_size:
            raise BackendError(f"DINO load_size {load_size} is below the patch size")
        self.load_size = load_size
        _make_overlapping(self._model, self.stride)
        self._facet = KeyFacet(self._model)
        self._compiled: dict[tuple[int, int], Any] = {}  # one traced graph per input size
        mean, std = loaded.normalization(IMAGENET_MEAN, IMAGENET_STD)
        self._mean, self._std = channel_tensor(mean), channel_tensor(std)

    @property
    def dim(self) -> int:
        return int(self._facet.key.out_features)

    def input_size(self, height: int, width: int) -> tuple[int, int]:
        """(h, w) fed to the ViT for a frame of height x width (shorter side = load_size)."""
        if self.load_size is None:
            return height, width
        scale = self.load_size / min(height, width)
        if height <= width:
            return self.load_size, int(width * scale)  # torchvision's resize(img, int) rule
        return int(height * scale), self.load_size

    def grid_size(self, height: int, width: int) -> tuple[int, int]:
        """Descriptor grid (rows, cols) for a frame of height x width."""
        h, w = self.input_size(height, width)
        return 1 + (h - self.patch_size) // self.stride, 1 + (w - self.patch_size) // self.stride

    def describe(self, image: ImageU8) -> DescriptorMap:
        check_rgb(image, "DINO")
        big_h, big_w = image.shape[:2]
        if min(self.input_size(big_h, big_w)) < self.patch_size:
            raise ValueError(
                f"DINO: a {big_w}x{big_h} frame is smaller than one {self.patch_size}-pixel "
                "patch; give a larger frame or set load_size"
            )
        pixels = self._preprocess(image)
        rows, cols = self.grid_size(big_h, big_w)
        with torch.inference_mode():
            keys = self._run(pixels)
        feats = keys[0].float().reshape(rows, cols, -1).cpu().numpy()
        return DescriptorMap(normalize(feats), (big_h, big_w))

    def _preprocess(self, image: ImageU8) -> torch.Tensor:
        dev = self.runtime.torch_device()
        x = torch.from_numpy(np.ascontiguousarray(image)).to(dev).permute(2, 0, 1)[None].float()
        x = x / 255.0
        size = self.input_size(*image.shape[:2])
        if size != tuple(image.shape[:2]):
            x = F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=True)
        x = (x - self._mean.to(dev)) / self._std.to(dev)
        return x.to(self.runtime.torch_dtype())

    def _run(self, pixels: torch.Tensor) -> torch.Tensor:
        key = (int(pixels.shape[2]), int(pixels.shape[3]))
        fn = self._compiled.get(key)
        if fn is None:
            fn = accelerate(self._facet, pixels, self.runtime.accelerate)
            self._compiled[key] = fn
        return fn(pixels)


class KeyFacet(nn.Module):
    """pixel_values -> keys of the last attention block without the CLS token (B, T, d).

    A forward hook on the last key projection captures it during the model's own
    forward pass, so this works across transformers versions and traces cleanly.
    """

    model: Any
    key: nn.Linear

    def __init__(self, model: Any) -> None:
        super().__init__()
        self.model = model
        self.key = last_key_projection(model)
        self._takes_interpolate_flag = _accepts_interpolate_flag(model)

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        captured: list[torch.Tensor] = []
        handle = self.key.register_forward_hook(lambda _m, _i, out: captured.append(out))
        try:
            if self._takes_interpolate_flag:
                self.model(pixel_values=pixel_values, interpolate_pos_encoding=True)
            else:
                self.model(pixel_values=pixel_values)
        finally:
            handle.remove()
        return captured[-1][:, 1:]  # token 0 is CLS


def last_key_projection(model: nn.Module) -> nn.Linear:
    """The key Linear of the last attention block (`k_proj` in transformers 5, `key` in 4)."""
    keys = [
        m for name, m in model.named_modules()
        if isinstance(m, nn.Linear) and name.rsplit(".", 1)[-1] in ("k_proj", "key")
    ]
    if not keys:
        raise BackendError(
            f"{type(model).__name__} has no attention key projection (k_proj / key); "
            "this transformers version is not supported"
        )
    return keys[-1]


def _accepts_interpolate_flag(model: nn.Module) -> bool:
    import inspect

    return "interpolate_pos_encoding" in inspect.signature(model.forward).parameters


def _patch_size(model: Any) -> int:
    p = model.config.patch_size
    return int(p if isinstance(p, int) else p[0])


def _make_overlapping(model: Any, stride: int) -> None:
    """Run the patch embedding at `stride` and interpolate position embeddings to the
    resulting grid (the reference implementation's patch_embed / _fix_pos_enc change).

    transformers interpolates to (H // patch, W // patch); with overlapping patches the
    grid is 1 + (H - patch) // stride, so the embeddings' method is replaced on this
    instance only.
    """
    embeddings: Any = model.embeddings
    embeddings.patch_embeddings.projection.stride = (stride, stride)
    patch = _patch_size(model)

    def interpolate_pos_encoding(
        self: Any, tokens: torch.Tensor, height: int, width: int
    ) -> torch.Tensor:
        pos = self.position_embeddings
        n, dim = pos.shape[1] - 1, pos.shape[2]
        side = int(math.sqrt(n))
        rows, cols = 1 + (height - patch) // stride, 1 + (width - patch) // stride
        grid = pos[:, 1:].reshape(1, side, side, dim).permute(0, 3, 1, 2)
        # bicubic in float32: in half precision it visibly shifts the embeddings
        grid = F.interpolate(grid.float(), size=(rows, cols), mode="bicubic", align_corners=False)
        grid = grid.to(pos.dtype).permute(0, 2, 3, 1).reshape(1, rows * cols, dim)
        return torch.cat([pos[:, :1], grid], dim=1)

    embeddings.interpolate_pos_encoding = types.MethodType(interpolate_pos_encoding, embeddings)

