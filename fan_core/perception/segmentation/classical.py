"""A weights-free, class-agnostic segmenter: colour edges + connected regions.

segment() returns two kinds of candidate masks, as SAM returns parts and wholes:
- regions: on a downsampled, median-filtered copy in Lab, every pair of neighbouring
  pixels whose colour differs by more than `edge_threshold` (Delta E, lightness weighted
  down) is an edge; the 4-connected regions between edges are the segments, and edge
  pixels are given to the neighbouring region of the closest mean colour, so the regions
  tile the image;
- objects: seen from above, the ground and other large surfaces are the colours that
  cover much of the frame (`background_fraction`); the connected blobs of the remaining
  pixels (closed by a pixel) are whole objects, a red car with its black wheels and
  windows in one mask.
Masks of at least `min_area_px` are returned, objects first, then regions by area.
Both see a dark frame (dusk) brought up to a daylit mean first, as a camera's
auto-exposure would: the thresholds are colour distances, which the dark squeezes.

segment_prompt(): a click returns the object under it (else the region); a box runs
GrabCut on a crop around the box (falling back to the regions that lie inside the box).
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from fan_core.perception.descriptors.color import check_rgb_u8
from fan_core.perception.detection.masks import refine_mask
from fan_core.perception.segmentation.base import Segmenter
from fan_core.types import BoolArray, FloatArray, ImageU8

IntArray = npt.NDArray[np.int64]
_SHIFTS = ((0, 1), (0, -1), (1, 0), (-1, 0))
# A frame darker than this (mean RGB, 0-1; daylit scenes 0.34-0.35) is brightened to it
# before the edges and colours are judged, by at most _MAX_GAIN: the thresholds are Lab
# distances, which the dark squeezes (at dusk, mean 0.09, a red car's edge against the
# grass fell under the edge threshold and its colour among the ground's, so a click on it
# took the whole frame).
_LIT_MEAN = 0.25
_MAX_GAIN = 4.0


class ClassicalSegmenter(Segmenter):
    """Colour-edge region segmenter.

    scale: work at 1/scale resolution (2: 160x120 for 320x240).
    edge_threshold: colour difference (Lab units, L scaled by lightness_weight) between
      neighbouring pixels that separates two regions.
    min_area_px: smallest mask returned by segment(), in frame pixels.
    max_masks: at most this many masks are returned.
    background_fraction: colours covering more of the frame than this are background
      for the object proposals.
    """

    name = "classical"

    def __init__(self, scale: int = 2, edge_threshold: float = 9.0,
                 lightness_weight: float = 0.5, min_area_px: int = 20, max_masks: int = 64,
                 background_fraction: float = 0.04) -> None:
        if scale < 1:
            raise ValueError(f"ClassicalSegmenter: scale must be >= 1, got {scale}")
        if edge_threshold <= 0:
            raise ValueError(
                f"ClassicalSegmenter: edge_threshold must be > 0, got {edge_threshold}")
        if max_masks < 1:
            raise ValueError(f"ClassicalSegmenter: max_masks must be >= 1, got {max_masks}")
        self.scale = scale
        self.edge_threshold = edge_threshold
        self.lightness_weight = lightness_weight
        self.min_area_px = min_area_px
        self.max_masks = max_masks
        self.background_fraction = background_fraction

    # -- regions ---------------------------------------------------------------------

    def _lab(self, image: ImageU8) -> npt.NDArray[np.float32]:
        big_h, big_w = image.shape[:2]
        h, w = max(1, big_h // self.scale), max(1, big_w // self.scale)
        small = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
        small = cv2.medianBlur(small, 3)  # removes speckle texture, keeps object edges
        rgb = small.astype(np.float32) * np.float32(1.0 / 255.0)
        gain = _exposure_gain(rgb)
        if gain > 1.0:
            rgb = np.minimum(rgb * np.float32(gain), np.float32(1.0))
        lab = np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2Lab), dtype=np.float32)
        lab[:, :, 0] *= np.float32(self.lightness_weight)
        return lab

    def regions(self, image: ImageU8) -> tuple[IntArray, int]:
        """Label image at working resolution (1..n, every pixel assigned) and n."""
        check_rgb_u8(image, "ClassicalSegmenter")
        return self._regions(self._lab(image))

    def _regions(self, lab: npt.NDArray[np.float32]) -> tuple[IntArray, int]:
        edge = np.zeros(lab.shape[:2], dtype=bool)
        t2 = self.edge_threshold ** 2
        dx = _sq_dist(lab[:, 1:], lab[:, :-1]) > t2
        dy = _sq_dist(lab[1:], lab[:-1]) > t2
        # Marking one pixel of every strong pair is enough to cut all 4-connected paths.
        edge[:, 1:] |= dx
        edge[1:] |= dy
        n, raw = cv2.connectedComponents((~edge).astype(np.uint8), connectivity=4)
        labels = np.asarray(raw, dtype=np.int64)
        return self._absorb_edges(labels, n - 1, lab), n - 1

    def _absorb_edges(self, labels: IntArray, n: int, lab: npt.NDArray[np.float32]
                      ) -> IntArray:
        """Give each edge pixel (label 0) to the 4-neighbour region of closest mean colour."""
        if n == 0:
            return np.ones_like(labels)
        h, w = labels.shape
        flat = labels.ravel().copy()
        colours = lab.reshape(-1, 3)
        counts = np.maximum(np.bincount(flat, minlength=n + 1), 1)
        means = np.stack([np.bincount(flat, weights=colours[:, c], minlength=n + 1) / counts
                          for c in range(3)], axis=1).astype(np.float32)
        rows, cols = np.divmod(np.arange(h * w), w)
        for _ in range(4):
            todo = np.flatnonzero(flat == 0)
            if len(todo) == 0:
                break
            r, c = rows[todo], cols[todo]
            best = np.zeros(len(todo), dtype=np.int64)
            best_d = np.full(len(todo), np.inf, dtype=np.float32)
            for dr, dc in _SHIFTS:
                rr, cc = r + dr, c + dc
                inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
                nb = np.where(inside, flat[np.clip(rr, 0, h - 1) * w + np.clip(cc, 0, w - 1)], 0)
                d = _sq_dist(colours[todo], means[nb])
                better = (nb > 0) & (d < best_d)
                best[better], best_d[better] = nb[better], d[better]
            flat[todo] = best  # pixels with no labelled neighbour yet stay 0 for the next pass
        if (flat == 0).any():  # thick edge bands: give leftovers to one more region
            flat[flat == 0] = n + 1
        return flat.reshape(h, w)

    def _upsample_labels(self, labels: IntArray, size: tuple[int, int]) -> IntArray:
        big_h, big_w = size
        if labels.shape == (big_h, big_w):
            return labels
        up = cv2.resize(labels.astype(np.int32), (big_w, big_h), interpolation=cv2.INTER_NEAREST)
        return up.astype(np.int64)

    # -- Segmenter -------------------------------------------------------------------

    def objects(self, lab: npt.NDArray[np.float32]) -> IntArray:
        """Label image (0 = background) of the blobs of infrequent colours."""
        h, w = lab.shape[:2]
        # Quantise (L scaled, a, b) into 8 x 16 x 16 bins; count with a 3x3x3 smoothing
        # so a colour on a bin edge is not split into two rare halves.
        lo = np.array([0.0, -100.0, -100.0], np.float32)
        step = np.array([50.0 * self.lightness_weight / 4.0, 12.5, 12.5], np.float32)
        dims = np.array([8, 16, 16])
        q = np.clip(((lab.reshape(-1, 3) - lo) / step).astype(np.int64), 0, dims - 1)
        flat = (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]
        hist = np.bincount(flat, minlength=int(dims.prod())).reshape(*dims).astype(np.float32)
        padded = np.pad(hist, 1)
        smooth = sum(padded[i: i + dims[0], j: j + dims[1], k: k + dims[2]]
                     for i in range(3) for j in range(3) for k in range(3))
        common = (smooth >= self.background_fraction * h * w).ravel()
        rare = ~common[flat].reshape(h, w)
        rare = cv2.morphologyEx(rare.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        _, labels = cv2.connectedComponents(rare, connectivity=8)
        return labels.astype(np.int64)

    def segment(self, image: ImageU8) -> BoolArray:
        check_rgb_u8(image, "ClassicalSegmenter.segment")
        big_h, big_w = image.shape[:2]
        lab = self._lab(image)
        masks = []
        for labels in (self.objects(lab), self._regions(lab)[0]):
            up = self._upsample_labels(labels, (big_h, big_w))
            areas = np.bincount(up.ravel())
            ids = np.flatnonzero(areas >= self.min_area_px)
            ids = ids[ids > 0]
            ids = ids[np.argsort(-areas[ids], kind="stable")]
            masks.append(up[None, :, :] == ids[:, None, None])
        return np.concatenate(masks)[: self.max_masks]

    def segment_prompt(self, image: ImageU8, point: tuple[float, float] | None = None,
                       box: FloatArray | None = None) -> BoolArray:
        check_rgb_u8(image, "ClassicalSegmenter.segment_prompt")
        big_h, big_w = image.shape[:2]
        if point is None and box is None:
            raise ValueError("ClassicalSegmenter.segment_prompt: give a point (u, v) or a box")
        if box is not None:
            return self._refine(image, self._prompt_box(image, np.asarray(box, dtype=float),
                                                        point))
        assert point is not None
        u, v = point
        if not (0 <= u < big_w and 0 <= v < big_h):
            raise ValueError(
                f"ClassicalSegmenter.segment_prompt: point ({u:.1f}, {v:.1f}) is outside the "
                f"{big_w}x{big_h} image")
        lab = self._lab(image)
        # The whole object under the click (a car with its wheels), unless the click is on
        # background or the blob is too large to be one object: then the colour region.
        objects = self.objects(lab)
        k = objects[min(int(v) // self.scale, objects.shape[0] - 1),
                    min(int(u) // self.scale, objects.shape[1] - 1)]
        if k > 0 and (objects == k).mean() <= 0.25:
            up = self._upsample_labels(objects, (big_h, big_w))
            return self._refine(image, up == k)
        up = self._upsample_labels(self._regions(lab)[0], (big_h, big_w))
        return self._refine(image, up == up[int(v), int(u)])

    def _refine(self, image: ImageU8, mask: BoolArray) -> BoolArray:
        """Regions come from the 1/scale image: re-decide their edges at full resolution
        (not for masks that cover most of the frame: those are background)."""
        if self.scale == 1 or mask.mean() > 0.5:
            return mask
        return refine_mask(image, mask, band_px=self.scale)

    def _prompt_box(self, image: ImageU8, box: FloatArray, point: tuple[float, float] | None
                    ) -> BoolArray:
        big_h, big_w = image.shape[:2]
        x0, y0 = int(np.clip(np.floor(box[0]), 0, big_w - 1)), int(
            np.clip(np.floor(box[1]), 0, big_h - 1))
        x1, y1 = int(np.clip(np.ceil(box[2]), x0 + 1, big_w)), int(
            np.clip(np.ceil(box[3]), y0 + 1, big_h))
        inside = np.zeros((big_h, big_w), dtype=bool)
        inside[y0:y1, x0:x1] = True
        centre = point if point is not None else ((x0 + x1) / 2.0, (y0 + y1) / 2.0)
        mask = self._grabcut(image, (x0, y0, x1, y1))
        if mask is not None and (mask & inside).any():
            return _component_at(mask & inside, centre)
        labels = self._upsample_labels(self.regions(image)[0], (big_h, big_w))
        mask = _regions_inside(labels, inside)
        if mask.any():
            return _component_at(mask, centre)
        # A box drawn inside the object: the region under its centre, if it fills the box
        # and is not much larger (then it is the background, not an object).
        under = labels == labels[int(centre[1]), int(centre[0])]
        if (under & inside).sum() >= 0.6 * inside.sum() and under.sum() <= 4 * inside.sum():
            return under
        return inside

    def _grabcut(self, image: ImageU8, box: tuple[int, int, int, int]) -> BoolArray | None:
        """GrabCut on a crop around the box; None where it cannot run (no background)."""
        big_h, big_w = image.shape[:2]
        x0, y0, x1, y1 = box
        margin = max(8, int(0.25 * max(x1 - x0, y1 - y0)))
        cx0, cy0 = max(x0 - margin, 0), max(y0 - margin, 0)
        cx1, cy1 = min(x1 + margin, big_w), min(y1 + margin, big_h)
        if (cx0, cy0, cx1, cy1) == (x0, y0, x1, y1) or min(x1 - x0, y1 - y0) < 2:
            return None
        crop = np.ascontiguousarray(image[cy0:cy1, cx0:cx1, ::-1])  # GrabCut wants BGR
        gc_mask = np.zeros(crop.shape[:2], dtype=np.uint8)
        bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
        rect = (x0 - cx0, y0 - cy0, x1 - x0, y1 - y0)
        try:
            cv2.grabCut(crop, gc_mask, rect, bgd, fgd, 3, cv2.GC_INIT_WITH_RECT)
        except cv2.error:
            return None
        out = np.zeros((big_h, big_w), dtype=bool)
        out[cy0:cy1, cx0:cx1] = (gc_mask == cv2.GC_FGD) | (gc_mask == cv2.GC_PR_FGD)
        return out


def _regions_inside(labels: IntArray, inside: BoolArray) -> BoolArray:
    """Union of the regions lying at least 70 % inside the box."""
    total = np.bincount(labels.ravel())
    within = np.bincount(labels[inside].ravel(), minlength=len(total))
    good = np.flatnonzero((total > 0) & (within >= 0.7 * total))
    return np.isin(labels, good[good > 0])


def _component_at(mask: BoolArray, point: tuple[float, float]) -> BoolArray:
    """The connected component of `mask` under `point`, else the largest one."""
    n, comp, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask
    u, v = int(np.clip(point[0], 0, mask.shape[1] - 1)), int(np.clip(point[1], 0,
                                                                       mask.shape[0] - 1))
    k = comp[v, u]
    if k == 0:
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return comp == k


def _exposure_gain(rgb: npt.NDArray[np.float32]) -> float:
    """The gain that lifts a dark frame (`rgb` 0-1) to _LIT_MEAN, as a camera's
    auto-exposure would; 1 for a frame that bright or brighter."""
    mean = float(rgb.mean())
    return float(np.clip(_LIT_MEAN / max(mean, 1e-6), 1.0, _MAX_GAIN))


def _sq_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distance over the last axis (3 channels), without numpy's slow small-axis
    reductions."""
    d0, d1, d2 = a[..., 0] - b[..., 0], a[..., 1] - b[..., 1], a[..., 2] - b[..., 2]
    return d0 * d0 + d1 * d1 + d2 * d2
