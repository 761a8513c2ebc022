"""Mask-level detection (the paper's SAM+DINO path, with any Seg and Desc).

Class-agnostic candidate masks -> mean-pooled descriptor per mask -> cosine against every
query -> multi-query argmax -> threshold alpha; a candidate lying within a larger one of
the same label is dropped (a part of a detected whole). Pooling is coverage-weighted on the grid,
so a mask smaller than a cell still gets a descriptor.
"""

from __future__ import annotations

import numpy as np

from fan_core.perception.descriptors.base import DescriptorMap
from fan_core.perception.detection.base import Detector, check_inputs, label_vectors, pool_masks
from fan_core.perception.detection.masks import refine_detections
from fan_core.perception.query import QuerySet
from fan_core.perception.segmentation.base import Segmenter
from fan_core.types import Detections, ImageU8


class MaskDetector(Detector):
    """Labels each of the segmenter's masks by its pooled descriptor.

    all_labels: also return masks labelled with environment queries (for display).
    refine: re-decide each returned mask's edge on the frame's pixels (masks.py).
    """

    name = "mask"

    def __init__(self, segmenter: Segmenter, alpha: float = 0.6, min_area_px: int = 20,
                 all_labels: bool = False, refine: bool = True) -> None:
        if not -1.0 <= alpha <= 1.0:
            raise ValueError(f"MaskDetector: alpha is a cosine in [-1, 1], got {alpha}")
        if min_area_px < 1:
            raise ValueError(f"MaskDetector: min_area_px must be >= 1, got {min_area_px}")
        self.segmenter = segmenter
        self.alpha = alpha
        self.min_area_px = min_area_px
        self.all_labels = all_labels
        self.refine = refine

    def detect(self, image: ImageU8, dmap: DescriptorMap, queries: QuerySet) -> Detections:
        check_inputs(image, dmap, queries, "MaskDetector.detect")
        masks = np.asarray(self.segmenter.segment(image), dtype=bool)
        det = self.classify(masks, dmap, queries)
        return refine_detections(image, det, dmap) if self.refine else det

    def classify(self, masks: np.ndarray, dmap: DescriptorMap, queries: QuerySet
                 ) -> Detections:
        """Label given candidate masks (N, H, W); keeps those labelled (target by default)."""
        big_h, big_w = dmap.image_size
        if len(masks) == 0:
            return Detections.empty(big_h, big_w, queries.labels)
        if masks.shape[1:] != (big_h, big_w):
            raise ValueError(
                f"MaskDetector: the segmenter returned masks of {masks.shape[1:]} for an image "
                f"of {(big_h, big_w)}; masks must have the frame's size"
            )
        masks = masks[masks.reshape(len(masks), -1).sum(axis=1) >= self.min_area_px]
        vectors, weight = pool_masks(dmap, masks)
        labels, scores = label_vectors(vectors, queries, self.alpha)
        keep = labels >= 0 if self.all_labels else labels == queries.target_index
        keep &= weight > 0
        kept = _drop_parts(masks, labels, np.flatnonzero(keep))
        order = kept[np.argsort(-scores[kept], kind="stable")]
        return Detections.from_masks(masks[order], scores[order].astype(np.float64),
                                     labels[order], queries.labels)


def _drop_parts(masks: np.ndarray, labels: np.ndarray, idx: np.ndarray,
                inside: float = 0.8) -> np.ndarray:
    """Of candidates with the same label, drop those lying mostly (`inside`) within a
    larger one: a car's body region goes when the whole car is a candidate too."""
    if len(idx) == 0:
        return idx.astype(np.int64)
    areas = masks[idx].reshape(len(idx), -1).sum(axis=1)
    kept: list[int] = []
    for j in idx[np.argsort(-areas, kind="stable")]:
        area = masks[j].sum()
        if not any(labels[k] == labels[j] and (masks[j] & masks[k]).sum() >= inside * area
                   for k in kept):
            kept.append(int(j))
    return np.array(kept, dtype=np.int64)
