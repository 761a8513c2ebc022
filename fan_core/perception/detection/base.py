"""The detector interface and the grid helpers every detector shares.

Per-pixel work (cosine maps, labelling, connected components) runs on the descriptor
grid; only the masks a detector returns are upsampled to the frame.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import cv2
import numpy as np
import numpy.typing as npt

from fan_core.perception.descriptors.base import DescriptorMap, F32Array, normalize
from fan_core.perception.linalg import inner_matmul, rows_matmul
from fan_core.perception.query import QuerySet
from fan_core.types import BoolArray, Detections, ImageU8

IntArray = npt.NDArray[np.int64]
_CV_MAX_CHANNELS = 512  # cv2.resize handles at most this many channels per call


class Detector(ABC):
    """Finds the queried objects in one frame: labelled candidate masks, scores = cosine."""

    name: str = "detector"

    @abstractmethod
    def detect(self, image: ImageU8, dmap: DescriptorMap, queries: QuerySet) -> Detections:
        """Candidates in `image` (whose descriptors are `dmap`), best score first.

        label_names are queries.labels; labels index them. Unless a detector says
        otherwise, only candidates labelled with the target are returned.
        """


def check_inputs(image: ImageU8, dmap: DescriptorMap, queries: QuerySet, who: str) -> None:
    if image.shape[:2] != dmap.image_size:
        raise ValueError(
            f"{who}: the image is {image.shape[1]}x{image.shape[0]} but the descriptors were "
            f"computed for {dmap.image_size[1]}x{dmap.image_size[0]}; describe this image"
        )
    if queries.dim != dmap.dim:
        raise ValueError(
            f"{who}: queries have {queries.dim} dimensions but the descriptors {dmap.dim}; "
            "encode the queries with the same descriptor backend"
        )


def cell_area_px(dmap: DescriptorMap) -> float:
    """Image pixels covered by one grid cell."""
    (h, w), (big_h, big_w) = dmap.grid_size, dmap.image_size
    return (big_h * big_w) / float(h * w)


def min_cells(dmap: DescriptorMap, min_area_px: float) -> int:
    """A minimum area in image pixels as a number of grid cells (at least 1)."""
    return max(1, int(np.ceil(min_area_px / cell_area_px(dmap) - 1e-9)))


def similarity(dmap: DescriptorMap, vectors: F32Array) -> F32Array:
    """(h*w, m) cosine of every grid cell against each of `vectors` (m, d)."""
    return rows_matmul(dmap.features.reshape(-1, dmap.dim),
                       np.asarray(vectors, dtype=np.float32).T)


def resize_stack(stack: F32Array, size_wh: tuple[int, int], interpolation: int) -> F32Array:
    """cv2.resize of a (h, w, K) stack for any K, returning (H, W, K)."""
    k = stack.shape[2]
    parts = []
    # INTER_AREA at a non-integer scale (e.g. DINO's 55 x 73 grid) takes at most 4 channels
    step = 4 if interpolation == cv2.INTER_AREA else _CV_MAX_CHANNELS
    for i in range(0, k, step):
        part = cv2.resize(np.ascontiguousarray(stack[:, :, i: i + step]), size_wh,
                          interpolation=interpolation)
        parts.append(part.reshape(size_wh[1], size_wh[0], -1))
    out = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=2)
    return np.asarray(out, dtype=np.float32)


def upsample_grid_masks(grid_masks: BoolArray, image_size: tuple[int, int]) -> BoolArray:
    """(K, h, w) grid masks -> (K, H, W) frame masks (bilinear, > 0.5: smooth edges that
    fall between cell centres rather than blocky cells)."""
    big_h, big_w = image_size
    k = len(grid_masks)
    if k == 0:
        return np.zeros((0, big_h, big_w), dtype=bool)
    if grid_masks.shape[1:] == (big_h, big_w):
        return grid_masks.astype(bool)
    stack = np.moveaxis(grid_masks.astype(np.float32), 0, -1)
    up = resize_stack(stack, (big_w, big_h), cv2.INTER_LINEAR)
    return np.moveaxis(up > 0.5, -1, 0)


def upsample_grid_mask(grid_mask: BoolArray, image_size: tuple[int, int]) -> BoolArray:
    return upsample_grid_masks(grid_mask[None], image_size)[0]


def grid_coverage(dmap: DescriptorMap, masks: BoolArray) -> F32Array:
    """(N, H, W) frame masks (or (N, h, w) grid masks) -> (h*w, N) covered fraction per cell."""
    h, w = dmap.grid_size
    if masks.shape[1:] == (h, w):
        return masks.reshape(len(masks), -1).T.astype(np.float32)
    stack = np.moveaxis(masks.astype(np.float32), 0, -1)
    return resize_stack(stack, (w, h), cv2.INTER_AREA).reshape(h * w, -1)


def pool_masks(dmap: DescriptorMap, masks: BoolArray) -> tuple[F32Array, F32Array]:
    """Coverage-weighted mean descriptor of each mask, re-normalised: (N, d), and the
    covered area in cells (N,) (0 for an empty mask, whose vector is zero)."""
    if len(masks) == 0:
        return np.zeros((0, dmap.dim), dtype=np.float32), np.zeros(0, dtype=np.float32)
    cover = grid_coverage(dmap, masks)
    weight = cover.sum(axis=0)
    vectors = inner_matmul(cover, dmap.features.reshape(-1, dmap.dim))
    return normalize(vectors), weight


def label_vectors(vectors: F32Array, queries: QuerySet, alpha: float
                  ) -> tuple[IntArray, F32Array]:
    """Multi-query argmax with threshold: label (index of the most similar query, -1 when
    its cosine is below alpha) and that cosine, for each of `vectors` (N, d)."""
    if len(vectors) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float32)
    sims = np.asarray(vectors, dtype=np.float32) @ queries.vectors.T
    best = np.argmax(sims, axis=1)
    score = sims[np.arange(len(sims)), best]
    return np.where(score >= alpha, best, -1).astype(np.int64), score


def close_gaps(binary: BoolArray) -> BoolArray:
    """Morphological closing by one cell: an object cut by a thin part that matches no query
    (a car's windscreen, a stripe) stays one component."""
    return cv2.morphologyEx(binary.astype(np.uint8), cv2.MORPH_CLOSE,
                            np.ones((3, 3), np.uint8)) > 0


def grid_components(binary: BoolArray, min_size: int, connectivity: int = 8
                    ) -> tuple[IntArray, int, npt.NDArray[np.int32]]:
    """Connected components of a grid binary map: (label image, count, stats).

    Components smaller than `min_size` cells are dropped and the rest renumbered 1..n.
    stats rows follow cv2.connectedComponentsWithStats (x, y, w, h, area), row 0 = background.
    """
    n, raw_comp, raw_stats, _ = cv2.connectedComponentsWithStats(
        binary.astype(np.uint8), connectivity=connectivity)
    comp = np.asarray(raw_comp, dtype=np.int64)
    stats = np.asarray(raw_stats, dtype=np.int32)
    keep = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= min_size) + 1
    if len(keep) == n - 1:
        return comp, n - 1, stats
    remap = np.zeros(n, dtype=np.int64)
    remap[keep] = np.arange(1, len(keep) + 1)
    return remap[comp], len(keep), np.concatenate([stats[:1], stats[keep]])

