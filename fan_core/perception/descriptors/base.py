"""The Desc interface: frame -> per-pixel descriptors, query -> one descriptor.

Backends compute descriptors on a grid coarser than the frame (DINO: stride 4;
the weights-free backend: a few pixels). `DescriptorMap` keeps them at that grid
and maps pixels and masks onto it, so the detector upsamples a mask (cheap)
instead of a H x W x d tensor (expensive). `upsampled()` gives the paper's
H x W x d tensor where it is really wanted.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from fan_core.types import BoolArray, ImageU8

F32Array = npt.NDArray[np.float32]


@dataclass(frozen=True)
class DescriptorMap:
    """Descriptors (h, w, d), L2-normalised along d, for an image of `image_size` (H, W)."""

    features: F32Array
    image_size: tuple[int, int]

    @property
    def grid_size(self) -> tuple[int, int]:
        return self.features.shape[0], self.features.shape[1]

    @property
    def dim(self) -> int:
        return int(self.features.shape[2])

    def grid_index(self, u: float, v: float) -> tuple[int, int]:
        """Grid cell (row, col) holding image pixel (u, v)."""
        h, w = self.grid_size
        big_h, big_w = self.image_size
        row = int(np.clip(v * h / big_h, 0, h - 1))
        col = int(np.clip(u * w / big_w, 0, w - 1))
        return row, col

    def at_pixel(self, u: float, v: float) -> F32Array:
        row, col = self.grid_index(u, v)
        return self.features[row, col]

    def grid_mask(self, mask: BoolArray) -> BoolArray:
        """An image-size mask resampled onto the descriptor grid (area-weighted, >= 50 %).

        A mask too small to cover half a cell keeps its most covered cell, so small
        objects still get a descriptor.
        """
        h, w = self.grid_size
        if mask.shape == (h, w):
            return mask
        cover = cv2.resize(mask.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
        small = cover >= 0.5
        if not small.any() and mask.any():
            small[np.unravel_index(int(np.argmax(cover)), cover.shape)] = True
        return small

    def pool(self, mask: BoolArray) -> F32Array:
        """Mean descriptor under `mask` (image-size or grid-size), re-normalised."""
        small = self.grid_mask(mask)
        if not small.any():
            raise ValueError("DescriptorMap.pool: the mask is empty; pool needs >= 1 pixel")
        return normalize(self.features[small].mean(axis=0))

    def upsampled(self) -> F32Array:
        """(H, W, d) descriptors at frame resolution (bilinear), re-normalised."""
        big_h, big_w = self.image_size
        if self.grid_size == (big_h, big_w):
            return self.features
        d = self.dim
        chans = [
            cv2.resize(self.features[:, :, i : i + 512], (big_w, big_h),
                       interpolation=cv2.INTER_LINEAR).reshape(big_h, big_w, -1)
            for i in range(0, d, 512)  # cv2.resize takes at most 512 channels
        ]
        return normalize(np.concatenate(chans, axis=2))

    def upsample_scores(self, scores: F32Array) -> F32Array:
        """A (h, w, ...) score map on the grid -> (H, W, ...) at frame resolution."""
        big_h, big_w = self.image_size
        if scores.shape[:2] == (big_h, big_w):
            return scores
        resized = cv2.resize(scores, (big_w, big_h), interpolation=cv2.INTER_LINEAR)
        return np.asarray(resized, dtype=np.float32)


def normalize(x: F32Array, axis: int = -1, eps: float = 1e-8) -> F32Array:
    """L2-normalise along `axis` (zero vectors stay zero)."""
    x = np.asarray(x, dtype=np.float32)
    return x / (np.linalg.norm(x, axis=axis, keepdims=True) + eps)


class DescriptorBackend(ABC):
    """A feature extractor: DINO, CLIP, or the weights-free backend used in CI."""

    name: str = "descriptor"

    @property
    @abstractmethod
    def dim(self) -> int:
        """Descriptor length d."""

    @abstractmethod
    def describe(self, image: ImageU8) -> DescriptorMap:
        """Per-pixel descriptors of an RGB uint8 (H, W, 3) image."""

    @property
    def supports_text(self) -> bool:
        return False

    def describe_text(self, text: str) -> F32Array:
        """One descriptor for a text query, in the same space as `describe`.

        Only backends with a text tower (CLIP) override this; `supports_text` tells.
        """
        raise NotImplementedError(
            f"descriptor backend {self.name!r} has no text encoder; "
            "give the query as a click, box or example image, or use the 'clip' backend"
        )
