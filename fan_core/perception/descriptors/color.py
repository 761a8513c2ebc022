"""The weights-free descriptor backend: colour as kernel features, mixture-aware.

A colour x = (L*, a*, b*) scaled by per-channel widths sigma is mapped to random Fourier
features z(x) = [cos(W x), sin(W x)] / sqrt(n), W ~ N(0, I) (orthogonal blocks for lower
variance). Then z(x) . z(y) ~= exp(-|x - y|^2 / 2): the cosine of two descriptors is a
Gaussian kernel of their colour distance, so alpha reads as a colour tolerance (cos 0.6
~ one sigma apart) and lightness and hue both count. |z| is exactly 1.

A grid cell (stride x stride pixels) is described by the kernel mean embedding of its
colours, the mean of z over its four 2 x 2 sub-blocks, re-normalised: a cell that is 70 %
red car and 30 % black window stays about 0.9 similar to red, where the kernel of its
mean colour (a dark red-grey) would be near 0. Cells whose sub-blocks all agree (most of
a frame) take z of their mean colour directly, which is the same up to rounding and
costs a quarter. Mean pooling over a mask then yields the mask's colour density, as the
paper's mean-pooled DINO descriptors do.

Fixed Lab coordinates (not centred on the frame's mean) keep a query taken on one frame
valid on every later frame, whatever else comes into view.
"""

from __future__ import annotations

import cv2
import numpy as np

from fan_core.perception.descriptors.base import (
    DescriptorBackend,
    DescriptorMap,
    F32Array,
    normalize,
)
from fan_core.perception.linalg import rows_matmul
from fan_core.types import ImageU8


def check_rgb_u8(image: ImageU8, who: str) -> None:
    """Raise a clear error unless `image` is an (H, W, 3) uint8 RGB array."""
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
        shape = getattr(image, "shape", None)
        raise ValueError(f"{who}: expected an RGB image of shape (H, W, 3), got shape {shape}")
    if image.dtype != np.uint8:
        raise ValueError(
            f"{who}: expected a uint8 image, got {image.dtype}; convert with "
            "np.clip(img * 255, 0, 255).astype(np.uint8) for float images in [0, 1]"
        )


def orthogonal_gaussian_frequencies(n: int, dim: int, seed: int) -> F32Array:
    """(dim, n) frequencies distributed as N(0, I) per column, built from orthogonal blocks.

    Orthogonal random features (Yu et al. 2016) approximate the Gaussian kernel with a
    lower variance than i.i.d. frequencies; the seed makes the backend deterministic.
    """
    rng = np.random.default_rng(seed)
    blocks = []
    for _ in range(-(-n // dim)):
        q, _ = np.linalg.qr(rng.standard_normal((dim, dim)))
        norms = np.sqrt(rng.chisquare(dim, size=dim))
        blocks.append(q * norms[None, :])
    return np.concatenate(blocks, axis=1)[:, :n].astype(np.float32)


class ColorDescriptor(DescriptorBackend):
    """Kernel colour descriptors on a `stride` grid (320x240 at stride 4 -> 80x60 x 96).

    sigma_lightness / sigma_chroma are in CIE Lab units; lightness gets the wider one
    because shading changes lightness more than hue. mixed_threshold: a cell is treated
    as a mixture when the RMS distance of its four sub-blocks from the cell's mean colour
    exceeds this (sigma units; 0.25 ~ one sub-block half a sigma away).
    """

    name = "color"

    def __init__(
        self,
        stride: int = 4,
        n_frequencies: int = 48,
        sigma_lightness: float = 22.0,
        sigma_chroma: float = 14.0,
        mixed_threshold: float = 0.25,
        seed: int = 0,
    ) -> None:
        if stride < 1:
            raise ValueError(f"ColorDescriptor: stride must be >= 1, got {stride}")
        if n_frequencies < 1:
            raise ValueError(f"ColorDescriptor: n_frequencies must be >= 1, got {n_frequencies}")
        for key, value in {"sigma_lightness": sigma_lightness,
                           "sigma_chroma": sigma_chroma}.items():
            if not value > 0:
                raise ValueError(f"ColorDescriptor: {key} must be > 0, got {value}")
        self.stride = stride
        self.n_frequencies = n_frequencies
        self.mixed_threshold = mixed_threshold
        inv_sigma = np.array([1.0 / sigma_lightness, 1.0 / sigma_chroma, 1.0 / sigma_chroma])
        # 8-bit Lab -> CIE Lab -> sigma units, as one affine map (cv2.transform).
        scale = np.array([100.0 / 255.0, 1.0, 1.0]) * inv_sigma
        offset = np.array([0.0, -128.0, -128.0]) * inv_sigma
        self._lab_affine = np.concatenate([np.diag(scale), offset[:, None]], axis=1
                                          ).astype(np.float32)
        self._freqs = orthogonal_gaussian_frequencies(n_frequencies, 3, seed)
        self._scale = np.float32(1.0 / np.sqrt(n_frequencies))

    @property
    def dim(self) -> int:
        return 2 * self.n_frequencies

    def grid_shape(self, height: int, width: int) -> tuple[int, int]:
        return max(1, height // self.stride), max(1, width // self.stride)

    def half_cells(self, image: ImageU8) -> F32Array:
        """(2h, 2w, 3) colours of the cells' 2 x 2 sub-blocks in sigma units (L*, a*, b*
        divided by their sigmas); cell (r, c) holds rows 2r..2r+1, columns 2c..2c+1."""
        check_rgb_u8(image, "ColorDescriptor.describe")
        h, w = self.grid_shape(*image.shape[:2])
        small = cv2.resize(image, (2 * w, 2 * h), interpolation=cv2.INTER_AREA)
        # 8-bit Lab (L * 255 / 100, a + 128, b + 128) is exact enough for sigmas of 14+.
        lab = cv2.cvtColor(small, cv2.COLOR_RGB2Lab).astype(np.float32)
        return np.asarray(cv2.transform(lab, self._lab_affine), dtype=np.float32)

    def describe(self, image: ImageU8) -> DescriptorMap:
        half = self.half_cells(image)
        h, w = half.shape[0] // 2, half.shape[1] // 2
        mean = np.asarray(cv2.resize(half, (w, h), interpolation=cv2.INTER_AREA),
                          dtype=np.float32)  # 2 x 2 box mean
        feats = self._features(mean.reshape(-1, 3))
        # Spread of the sub-blocks about the cell's mean colour (sigma units, RMS).
        sq = cv2.resize(half * half, (w, h), interpolation=cv2.INTER_AREA)
        var = sq[:, :, 0] + sq[:, :, 1] + sq[:, :, 2]
        var -= mean[:, :, 0] ** 2 + mean[:, :, 1] ** 2 + mean[:, :, 2] ** 2
        mixed = np.flatnonzero(var.ravel() > self.mixed_threshold ** 2)
        if len(mixed):
            r, c = np.divmod(mixed, w)
            parts = np.stack([half[2 * r + dr, 2 * c + dc] for dr in (0, 1) for dc in (0, 1)],
                             axis=1)  # (n, 4, 3)
            z = self._features(parts.reshape(-1, 3)).reshape(len(mixed), 4, -1)
            feats[mixed] = normalize(z[:, 0] + z[:, 1] + z[:, 2] + z[:, 3])
        return DescriptorMap(feats.reshape(h, w, -1), (image.shape[0], image.shape[1]))

    def _features(self, colours: F32Array) -> F32Array:
        """(N, 3) colours in sigma units -> (N, 2n) unit-norm kernel features."""
        n = self.n_frequencies
        phase = rows_matmul(colours, self._freqs)
        out = np.empty((len(colours), 2 * n), dtype=np.float32)
        np.cos(phase, out=out[:, :n])
        np.sin(phase, out=out[:, n:])
        out *= self._scale
        return out
