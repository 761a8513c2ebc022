"""Splitting a look-alike off the target's mask: two same-coloured objects that touch are
one connected component on the descriptor grid and after refinement, and that merged
mask's centroid lies between them, so the track drifts onto the look-alike.

The tracker knows the target's shape from the last frames (its mask, `Template`) and
where it should be (the prediction). `split_merged` places that shape on the merged mask
by matching a hat kernel - +1 on the shape, -1 on a ring around it - near the predicted
centroid: inside the shape the merged mask counts, and on the sides where the target
touches nothing the ring must fall on empty ground, so the placement locks onto the
target's free edges whatever touches the others (a plain overlap score has a plateau as
wide as the look-alike). What lies outside the placed shape is the look-alike; the
pixels in between go to whichever core is nearer, which lets the shape follow the
target's turning and growing without creeping onto the look-alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fan_core.perception.detection.masks import describe_mask
from fan_core.types import BoolArray, FloatArray


@dataclass(frozen=True)
class Template:
    """The target's shape: a mask crop and its centroid (u, v) inside the crop."""

    mask: BoolArray
    centroid: tuple[float, float]

    @property
    def area(self) -> int:
        return int(self.mask.sum())

    @staticmethod
    def of(mask: BoolArray, box: FloatArray | None = None) -> Template | None:
        """The template of a frame mask (None: empty); box: its xyxy box, when known."""
        if box is None:
            box = describe_mask(mask).box
        x0, y0, x1, y1 = (int(b) for b in box)
        if x1 <= x0 or y1 <= y0:
            return None
        crop = np.ascontiguousarray(mask[y0:y1, x0:x1])
        if not crop.any():
            return None
        ys, xs = np.nonzero(crop)
        return Template(crop, (float(xs.mean() + 0.5), float(ys.mean() + 0.5)))


@dataclass(frozen=True)
class Split:
    """The target's part of a merged mask (frame size), the rest (the look-alike), and
    where the template was placed (its centroid, u, v)."""

    target: BoolArray
    rest: BoolArray
    placed_centroid: tuple[float, float]


def split_merged(merged: BoolArray, template: Template, predicted: tuple[float, float],
                 search_px: float, edge_px: int | None = None, min_rest: float = 0.2
                 ) -> Split | None:
    """The target's part of `merged` (H, W), or None when nothing of at least `min_rest`
    of the template's area lies outside the placed template (the mask only grew: a
    change of view, not a look-alike).

    predicted: where the target's centroid should be (pixels); search_px: how far from it
    the template may be placed. edge_px: the ring's width, and the slack around the
    placed shape inside which pixels are decided by the nearer core (default: a tenth of
    the target's size, at least 2 pixels, so it scales with the resolution)."""
    t_area = template.area
    if t_area == 0 or not merged.any():
        return None
    ring = max(2, int(round(0.1 * np.sqrt(t_area)))) if edge_px is None else max(1, edge_px)
    shape = np.pad(template.mask, ring).astype(np.uint8)
    placed = _place(merged, shape, template, predicted, search_px, ring)
    if placed is None:
        return None
    (top, left), centroid = placed
    # Divide on the bounding crop of the merged mask and the placed shape only.
    big_h, big_w = merged.shape
    rows = np.flatnonzero(merged.any(axis=1))
    cols = np.flatnonzero(merged.any(axis=0))
    r0 = max(min(int(rows[0]), top) - ring - 1, 0)
    r1 = min(max(int(rows[-1]) + 1, top + shape.shape[0]) + ring + 1, big_h)
    c0 = max(min(int(cols[0]), left) - ring - 1, 0)
    c1 = min(max(int(cols[-1]) + 1, left + shape.shape[1]) + ring + 1, big_w)
    on_crop = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
    _paste(on_crop, shape, top - r0, left - c0)
    part = _divide(np.ascontiguousarray(merged[r0:r1, c0:c1]), on_crop.astype(bool), ring,
                   min_rest * t_area)
    if part is None:
        return None
    target = np.zeros_like(merged)
    target[r0:r1, c0:c1] = part
    return Split(target, merged & ~target, centroid)


def _place(merged: BoolArray, shape: np.ndarray, template: Template,
           predicted: tuple[float, float], search_px: float, ring: int
           ) -> tuple[tuple[int, int], tuple[float, float]] | None:
    """Where the hat kernel of `shape` (the template padded by `ring`) scores best on
    `merged` with the template's centroid within search_px of `predicted`: the padded
    shape's top-left (row, col) in the frame and the centroid (u, v); None when no
    placement is that near."""
    th, tw = template.mask.shape
    search = max(1, int(np.ceil(search_px)))
    # The crop: the search window around the prediction, with room for the kernel.
    half_w, half_h = tw / 2.0 + ring + search + 1, th / 2.0 + ring + search + 1
    big_h, big_w = merged.shape
    x0, x1 = int(np.floor(predicted[0] - half_w)), int(np.ceil(predicted[0] + half_w))
    y0, y1 = int(np.floor(predicted[1] - half_h)), int(np.ceil(predicted[1] + half_h))
    cx0, cx1, cy0, cy1 = max(x0, 0), min(x1, big_w), max(y0, 0), min(y1, big_h)
    if cx1 <= cx0 or cy1 <= cy0:
        return None
    crop = np.zeros((y1 - y0, x1 - x0), dtype=np.float32)
    crop[cy0 - y0:cy1 - y0, cx0 - x0:cx1 - x0] = merged[cy0:cy1, cx0:cx1]
    size = 2 * ring + 1
    grown = cv2.dilate(shape, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)))
    kernel = shape.astype(np.float32) - (grown & ~shape.astype(bool)).astype(np.float32)
    response = cv2.matchTemplate(crop, kernel, cv2.TM_CCORR)
    # Kernel top-left (i, j) puts the template's centroid at (j + ring + cu, i + ring + cv).
    ii, jj = np.mgrid[0:response.shape[0], 0:response.shape[1]]
    cu = jj + ring + template.centroid[0] + x0
    cv_ = ii + ring + template.centroid[1] + y0
    dist = np.hypot(cu - predicted[0], cv_ - predicted[1])
    allowed = dist <= search_px
    if not allowed.any():
        return None
    # Ties (a symmetric shape, a wide plateau) go to the placement nearest the prediction.
    merit = np.where(allowed, response - 1e-3 * dist, -np.inf)
    i, j = np.unravel_index(int(np.argmax(merit)), merit.shape)
    return (int(i) + y0, int(j) + x0), (float(cu[i, j]), float(cv_[i, j]))


def _paste(dst: np.ndarray, src: np.ndarray, top: int, left: int) -> None:
    """dst[top:, left:] |= src, clipped to dst."""
    h, w = dst.shape
    sh, sw = src.shape
    r0, c0 = max(top, 0), max(left, 0)
    r1, c1 = min(top + sh, h), min(left + sw, w)
    if r1 > r0 and c1 > c0:
        dst[r0:r1, c0:c1] |= src[r0 - top:r1 - top, c0 - left:c1 - left]


def _divide(merged: BoolArray, placed: BoolArray, edge_px: int, min_rest: float
            ) -> BoolArray | None:
    """Cores: the placed shape eroded by edge_px (the target) and the merged mask beyond
    it grown by edge_px (the look-alike), equally far from the shape's edge, so the
    boundary between them stays on it; every merged pixel goes to the nearer core."""
    size = 2 * edge_px + 1
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    m8 = merged.view(np.uint8)
    p8 = placed.astype(np.uint8)
    core = np.asarray(cv2.erode(p8, disc), dtype=np.uint8) & m8
    rest = m8 & (1 - np.asarray(cv2.dilate(p8, disc), dtype=np.uint8))
    # Opened: a strip along the shape's edge (the target seen a little larger, or placed
    # a pixel off) is no look-alike, whatever its area.
    rest = np.asarray(cv2.morphologyEx(rest, cv2.MORPH_OPEN, disc), dtype=np.uint8)
    n, comp, stats, _ = cv2.connectedComponentsWithStats(rest, connectivity=8)
    big = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= min_rest) + 1
    if len(big) == 0 or not core.any():
        return None
    other = np.isin(comp, big).astype(np.uint8)
    d_core = cv2.distanceTransform(1 - core, cv2.DIST_L2, 3)
    d_other = cv2.distanceTransform(1 - other, cv2.DIST_L2, 3)
    target = merged & (d_core <= d_other)
    # Only what connects to the core: stray bits of the look-alike are not the target.
    n, comp = cv2.connectedComponents(target.view(np.uint8), connectivity=8)
    if n > 2:
        touching = np.unique(comp[core.astype(bool)])
        target = np.isin(comp, touching[touching > 0])
    return np.asarray(target, dtype=bool)
