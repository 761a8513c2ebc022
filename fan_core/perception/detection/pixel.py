"""Pixel-level detection, the paper's DINO-SOLO path (with any descriptor backend).

(i) descriptors of the frame, (ii) cosine of every pixel (grid cell) against every query,
(iii) argmax over queries, (iv) threshold alpha, (v) binary map of the target label,
closed by one cell so thin unmatched parts do not split an object, (vi)
cv2.connectedComponents, then a minimum area. All on the grid; only the returned masks
are upsampled (and refined on the frame's pixels, detection/masks.py); components whose
refined masks touch are one object (a drone's four rotor disks around its body).
"""

from __future__ import annotations

import cv2
import numpy as np

from fan_core.perception.descriptors.base import DescriptorMap
from fan_core.perception.detection.base import (
    Detector,
    check_inputs,
    close_gaps,
    grid_components,
    min_cells,
    similarity,
)
from fan_core.perception.detection.masks import (
    FrameMask,
    detections_from_frame_masks,
    frame_mask,
    merge_frame_masks,
    touching_groups,
)
from fan_core.perception.query import QuerySet
from fan_core.types import Detections, ImageU8


class PixelDetector(Detector):
    """DINO-SOLO: per-cell cosine, multi-query argmax, threshold, connected components.

    alpha: cosine threshold (paper: 0.6 with a single query, 0.4 with several).
    min_area_px: components smaller than this (in frame pixels) are dropped.
    all_labels: also return the components of the environment labels (for display).
    refine: re-decide each returned mask's edge on the frame's pixels (masks.py), so
      masks are sharper than the descriptor grid.
    """

    name = "pixel"

    def __init__(self, alpha: float = 0.6, min_area_px: int = 20, all_labels: bool = False,
                 refine: bool = True) -> None:
        if not -1.0 <= alpha <= 1.0:
            raise ValueError(f"PixelDetector: alpha is a cosine in [-1, 1], got {alpha}")
        if min_area_px < 1:
            raise ValueError(f"PixelDetector: min_area_px must be >= 1, got {min_area_px}")
        self.alpha = alpha
        self.min_area_px = min_area_px
        self.all_labels = all_labels
        self.refine = refine

    def label_map(self, dmap: DescriptorMap, queries: QuerySet
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(h, w) label per cell (-1 = unlabelled), (h, w) cosine with that label, and the
        (h * w, m) cosines with every query."""
        h, w = dmap.grid_size
        sims = similarity(dmap, queries.vectors)
        best = np.argmax(sims, axis=1)
        score = np.take_along_axis(sims, best[:, None], axis=1)[:, 0]
        labels = np.where(score >= self.alpha, best, -1)
        return labels.reshape(h, w), score.reshape(h, w), sims

    def detect(self, image: ImageU8, dmap: DescriptorMap, queries: QuerySet) -> Detections:
        check_inputs(image, dmap, queries, "PixelDetector.detect")
        h, w = dmap.grid_size
        labels, _, sims = self.label_map(dmap, queries)
        best = np.argmax(sims, axis=1).reshape(h, w)
        wanted = range(len(queries.labels)) if self.all_labels else [queries.target_index]
        # The grid under-counts an object by its mixed edge cells: filter loosely here and
        # exactly on the frame mask below.
        min_size = min_cells(dmap, self.min_area_px / 4.0)
        fms: list[FrameMask] = []
        scores: list[float] = []
        kinds: list[int] = []
        for k in wanted:
            comp, n, stats = grid_components(close_gaps(labels == k), min_size)
            if n == 0:
                continue
            label_sim = np.ascontiguousarray(sims[:, k])
            sums = np.bincount(comp.ravel(), weights=label_sim, minlength=n + 1)[1:]
            # Where refinement may sample the background: cells clearly unlike this label
            # or more like another query (the ground, the tunnel).
            background = (label_sim < 0.5 * self.alpha).reshape(h, w) | (best != k)
            parts = [frame_mask(comp == j + 1, dmap, image if self.refine else None,
                                background) for j in range(n)]
            cells = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
            for group in touching_groups(parts):
                fm = parts[group[0]] if len(group) == 1 else merge_frame_masks(
                    [parts[j] for j in group])
                if fm.area >= self.min_area_px:
                    fms.append(fm)
                    scores.append(float(sums[group].sum() / cells[group].sum()))
                    kinds.append(k)
        if not fms:
            return Detections.empty(*dmap.image_size, queries.labels)
        order = np.argsort(-np.asarray(scores), kind="stable")
        return detections_from_frame_masks([fms[i] for i in order], np.asarray(scores)[order],
                                           np.asarray(kinds)[order], queries.labels)
