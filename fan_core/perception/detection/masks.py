"""From grid masks to frame masks: upsampling and edge refinement, on crops.

A mask found on a stride-s descriptor grid is right to about one cell. It is upsampled
bilinearly (> 0.5, so edges fall between cell centres), then re-decided on the pixels
within about a cell of its edge (refine_crop): what resembles the object's core, or does
not resemble the ground around it, is object. Refinement uses colours, not descriptors,
so it sharpens the masks of any backend (DINO's too), and it completes multi-coloured
objects (a red car's black wheels and windows) that a colour query matches only in part.

Everything runs on the object's bounding crop, never on the whole frame: a small object
costs tens of microseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fan_core.perception.descriptors.base import DescriptorMap
from fan_core.perception.linalg import rows_matmul
from fan_core.types import BoolArray, Detections, FloatArray, ImageU8


@dataclass(frozen=True)
class FrameMask:
    """A frame-size mask with its tight xyxy box, area (pixels) and centroid (u, v)."""

    mask: BoolArray
    box: FloatArray
    area: int
    centroid: tuple[float, float]


def _lab(rgb: ImageU8, lightness_weight: float) -> np.ndarray:
    """Lab (L scaled by lightness_weight) from OpenCV's 8-bit Lab, which is exact to about
    one unit, far below the tolerances used here, and several times faster."""
    affine = np.array([[100.0 / 255.0 * lightness_weight, 0.0, 0.0, 0.0],
                       [0.0, 1.0, 0.0, -128.0], [0.0, 0.0, 1.0, -128.0]], dtype=np.float32)
    # cv2.transform: one pass, several times faster than numpy's broadcast multiply-add.
    return np.asarray(cv2.transform(cv2.cvtColor(rgb, cv2.COLOR_RGB2Lab).astype(np.float32),
                                    affine), dtype=np.float32)


def refine_crop(image_crop: ImageU8, mask_crop: BoolArray, band_px: int,
                background: BoolArray | None = None, lightness_weight: float = 0.5,
                background_tol: float = 14.0, max_samples: int = 48) -> BoolArray:
    """Re-decide the edge of a coarse mask on the pixels.

    core: the mask eroded by band_px (surely object). band: up to 2 band_px around the
    mask. Background samples: colours of a ring just outside the band, restricted to
    `background` (pixels known not to be the object, e.g. cells unlike the query) when
    given, so that a ring crossing a part of the object the coarse mask missed does not
    take that part for background. A band pixel is
    object when it is closer to some core colour than to every background sample, or
    when it is unlike every background sample (by more than `background_tol`, Lab units
    with L scaled by lightness_weight): seen from above, whatever is not ground-like next
    to the object is the object's own wheels, windows or lights. Holes are filled and
    only parts touching the core are kept.

    The crop must leave 3 band_px + 1 pixels around the mask where the frame continues.
    """
    crop = mask_crop.view(np.uint8)
    if band_px < 1 or not cv2.countNonZero(crop):
        return mask_crop
    grow = 2 * band_px
    # Distances to the mask (outside) and to its edge (inside) replace three dilations
    # and an erosion by discs.
    d_out = cv2.distanceTransform(1 - crop, cv2.DIST_L2, 3)
    d_in = cv2.distanceTransform(crop, cv2.DIST_L2, 3)
    reach = d_out <= grow
    outside = (d_out > grow) & (d_out <= grow + band_px)
    # Background evidence must cover a good part of the ring, or its few samples would
    # not represent the surroundings.
    n_out = cv2.countNonZero(outside.view(np.uint8))
    if background is not None:
        known = outside & background
        if cv2.countNonZero(known.view(np.uint8)) >= 0.3 * n_out:
            outside = known
    if n_out == 0:
        return mask_crop
    inner = d_in > band_px
    lab = _lab(image_crop, lightness_weight)
    bg_samples = _samples(lab[outside], max_samples)
    core = inner if cv2.countNonZero(inner.view(np.uint8)) >= 4 else mask_crop.copy()
    # The core keeps only pixels unlike the surroundings: a thin sliver (an object half in
    # a tunnel) cannot be eroded, and a closed coarse mask spans the ground between a
    # drone's rotors.
    core[core] = _nearest_sq(lab[core], bg_samples) > (0.5 * background_tol) ** 2
    if cv2.countNonZero(core.view(np.uint8)) < 4:
        return mask_crop
    band = reach & ~core
    pixels = lab[band]
    d_bg = _nearest_sq(pixels, bg_samples)
    is_object = d_bg > background_tol ** 2
    groundish = np.flatnonzero(~is_object)  # only these need the comparison with the core
    is_object[groundish] = _nearest_sq(pixels[groundish],
                                       _samples(lab[core], max_samples)) < d_bg[groundish]
    refined = core.copy()
    refined[band] = is_object
    # Keep only what touches the core: stray look-alike pixels in the band are not the object.
    n, comp = cv2.connectedComponents(refined.view(np.uint8), connectivity=8)
    if n > 2:
        touching = np.unique(comp[core])
        refined = np.isin(comp, touching[touching > 0])
    return _fill_holes(refined)


def _samples(colours: np.ndarray, count: int, step: float = 3.0) -> np.ndarray:
    """The distinct colours (to `step` Lab units) among `colours`, at most `count` of them,
    evenly spaced (deterministic): flat-shaded surfaces have only a handful."""
    if len(colours) == 0:
        return colours
    q = np.round(colours * np.float32(1.0 / step)).astype(np.int64) + 512  # Lab in +-1536
    keys = np.unique((q[:, 0] << 20) | (q[:, 1] << 10) | q[:, 2])  # 1-D unique: fast
    if len(keys) > count:
        keys = keys[np.linspace(0, len(keys) - 1, count).astype(np.int64)]
    distinct = np.stack([keys >> 20, (keys >> 10) & 1023, keys & 1023], axis=1) - 512
    return distinct.astype(np.float32) * np.float32(step)


def _nearest_sq(points: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Squared distance of each point (n, 3) to its nearest sample (k, 3)."""
    if len(points) == 0 or len(samples) == 0:
        return np.full(len(points), np.inf, dtype=np.float32)
    cross = rows_matmul(points, samples.T)
    d = _sq_norm(samples)[None, :] - 2.0 * cross
    return np.maximum(d.min(axis=1) + _sq_norm(points), 0.0)


def _sq_norm(x: np.ndarray) -> np.ndarray:
    """Row-wise squared norm of (n, 3), avoiding numpy's slow reductions over 3 columns."""
    return x[:, 0] * x[:, 0] + x[:, 1] * x[:, 1] + x[:, 2] * x[:, 2]


def _fill_holes(mask: BoolArray) -> BoolArray:
    """`mask` with the background regions that do not reach the crop's border filled."""
    inv = (~mask).view(np.uint8)
    n, comp, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    if n <= 2:
        return mask
    h, w = mask.shape
    x, y = stats[1:, cv2.CC_STAT_LEFT], stats[1:, cv2.CC_STAT_TOP]
    x1, y1 = x + stats[1:, cv2.CC_STAT_WIDTH], y + stats[1:, cv2.CC_STAT_HEIGHT]
    inside = np.flatnonzero((x > 0) & (y > 0) & (x1 < w) & (y1 < h)) + 1
    if len(inside) == 0:
        return mask
    return mask | np.isin(comp, inside)


def refine_mask(image: ImageU8, mask: BoolArray, band_px: int = 4,
                background: BoolArray | None = None) -> BoolArray:
    """`mask` (H, W) with its edge re-decided on the pixels (refine_crop); `background`
    (H, W), where given, marks pixels known not to be the object."""
    if band_px < 1 or not mask.any():
        return mask
    r0, r1, c0, c1 = _bbox(mask)
    big_h, big_w = mask.shape
    pad = 3 * band_px + 2
    r0, r1 = max(r0 - pad, 0), min(r1 + pad, big_h)
    c0, c1 = max(c0 - pad, 0), min(c1 + pad, big_w)
    out = mask.copy()
    bg = background[r0:r1, c0:c1] if background is not None else None
    out[r0:r1, c0:c1] = refine_crop(np.ascontiguousarray(image[r0:r1, c0:c1]),
                                    mask[r0:r1, c0:c1], band_px, bg)
    return out


def band_px(dmap: DescriptorMap) -> int:
    """Refinement band: one grid cell."""
    (h, w), (big_h, big_w) = dmap.grid_size, dmap.image_size
    return max(1, int(round(0.5 * (big_h / h + big_w / w))))


def frame_mask(grid_mask: BoolArray, dmap: DescriptorMap, image: ImageU8 | None = None,
               background: BoolArray | None = None) -> FrameMask:
    """A grid mask (h, w) as a frame mask, refined on `image` when it is given.

    background: (h, w) grid cells known not to be the object (see refine_crop).

    Upsampling and refinement run on the mask's bounding crop (plus a margin), which
    gives exactly what a whole-frame bilinear resize would where the grid divides the
    frame evenly.
    """
    (h, w), (big_h, big_w) = dmap.grid_size, dmap.image_size
    full = np.zeros((big_h, big_w), dtype=bool)
    if not grid_mask.any():
        return FrameMask(full, np.zeros(4), 0, (0.0, 0.0))
    band = band_px(dmap)
    margin = 2 + int(np.ceil((3 * band + 2) * h / big_h))  # interpolation + refinement
    r0, r1, c0, c1 = _bbox(grid_mask)
    r0, r1, c0, c1 = max(r0 - margin, 0), min(r1 + margin, h), max(c0 - margin, 0), \
        min(c1 + margin, w)
    if big_h % h == 0 and big_w % w == 0:
        sy, sx = big_h // h, big_w // w
        y0, y1, x0, x1 = r0 * sy, r1 * sy, c0 * sx, c1 * sx
        sub = grid_mask[r0:r1, c0:c1].astype(np.float32)
        crop = cv2.resize(sub, (x1 - x0, y1 - y0), interpolation=cv2.INTER_LINEAR) > 0.5
    else:
        y0, y1 = int(r0 * big_h / h), min(int(np.ceil(r1 * big_h / h)), big_h)
        x0, x1 = int(c0 * big_w / w), min(int(np.ceil(c1 * big_w / w)), big_w)
        up = cv2.resize(grid_mask.astype(np.float32), (big_w, big_h),
                        interpolation=cv2.INTER_LINEAR) > 0.5
        crop = up[y0:y1, x0:x1]
    if not crop.any():  # a thin sliver can vanish when upsampled: keep its cells
        up = cv2.resize(grid_mask.astype(np.uint8), (big_w, big_h),
                        interpolation=cv2.INTER_NEAREST) > 0
        crop = up[y0:y1, x0:x1]
    if image is not None:
        bg = None
        if background is not None:
            # One cell in from its edge: a background cell next to the object may still
            # hold a wheel or a window of it.
            sure = cv2.erode(background[r0:r1, c0:c1].astype(np.uint8), np.ones((3, 3), np.uint8),
                             borderType=cv2.BORDER_REPLICATE)
            bg = cv2.resize(sure, (x1 - x0, y1 - y0), interpolation=cv2.INTER_NEAREST) > 0
        crop = refine_crop(np.ascontiguousarray(image[y0:y1, x0:x1]), crop, band, bg)
    full[y0:y1, x0:x1] = crop
    return _describe(full, crop, y0, x0)


def _describe(full: BoolArray, crop: BoolArray, y0: int, x0: int) -> FrameMask:
    ys, xs = np.nonzero(crop)
    if len(xs) == 0:
        return FrameMask(full, np.zeros(4), 0, (0.0, 0.0))
    box = np.array([xs.min() + x0, ys.min() + y0, xs.max() + 1 + x0, ys.max() + 1 + y0],
                   dtype=float)
    return FrameMask(full, box, len(xs), (float(xs.mean() + 0.5 + x0),
                                          float(ys.mean() + 0.5 + y0)))


def touches_border(box: FloatArray, image_size: tuple[int, int]) -> bool:
    """Whether a box (xyxy, pixels) reaches the border of an (H, W) image: its object is
    cut by the image's edge, partly out of view rather than hidden."""
    big_h, big_w = image_size
    x0, y0, x1, y1 = box
    return bool(x0 <= 1 or y0 <= 1 or x1 >= big_w - 1 or y1 >= big_h - 1)


def describe_mask(mask: BoolArray) -> FrameMask:
    """Box, area and centroid of a frame mask."""
    if not mask.any():
        return FrameMask(mask, np.zeros(4), 0, (0.0, 0.0))
    r0, r1, c0, c1 = _bbox(mask)
    return _describe(mask, mask[r0:r1, c0:c1], r0, c0)


def _bbox(mask: BoolArray) -> tuple[int, int, int, int]:
    """(r0, r1, c0, c1), end-exclusive, of a non-empty mask."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def touching_groups(fms: list[FrameMask]) -> list[list[int]]:
    """Indices of FrameMasks grouped by overlap or touch (8-neighbourhood), transitively."""
    parent = list(range(len(fms)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(len(fms)):
        for j in range(i + 1, len(fms)):
            if fms[i].area and fms[j].area and _touch(fms[i], fms[j]):
                parent[root(j)] = root(i)
    groups: dict[int, list[int]] = {}
    for i in range(len(fms)):
        groups.setdefault(root(i), []).append(i)
    return list(groups.values())


def _touch(a: FrameMask, b: FrameMask) -> bool:
    ax0, ay0, ax1, ay1 = a.box
    bx0, by0, bx1, by1 = b.box
    if ax0 > bx1 or bx0 > ax1 or ay0 > by1 or by0 > ay1:
        return False
    y0, y1 = int(max(min(ay0, by0) - 1, 0)), int(max(ay1, by1) + 1)
    x0, x1 = int(max(min(ax0, bx0) - 1, 0)), int(max(ax1, bx1) + 1)
    grown = cv2.dilate(a.mask[y0:y1, x0:x1].astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    return bool((grown & b.mask[y0:y1, x0:x1]).any())


def merge_frame_masks(fms: list[FrameMask]) -> FrameMask:
    """The union of several FrameMasks."""
    return describe_mask(np.logical_or.reduce([f.mask for f in fms]))


def detections_from_frame_masks(fms: list[FrameMask], scores: FloatArray, labels: np.ndarray,
                                label_names: tuple[str, ...]) -> Detections:
    """Detections built from FrameMasks (boxes already known, no whole-frame scans)."""
    if not fms:
        raise ValueError("detections_from_frame_masks: no masks; use Detections.empty")
    return Detections(np.stack([f.mask for f in fms]), np.stack([f.box for f in fms]),
                      np.asarray(scores, dtype=float), np.asarray(labels, dtype=np.int64),
                      label_names)


def refine_detections(image: ImageU8, det: Detections, dmap: DescriptorMap) -> Detections:
    """`det` (frame masks from any source) with every edge re-decided on the frame's pixels."""
    if len(det) == 0:
        return det
    band = band_px(dmap)
    fms = [describe_mask(refine_mask(image, m, band)) for m in det.masks]
    out = detections_from_frame_masks(fms, det.scores, det.labels, det.label_names)
    out.extras.update(det.extras)
    return out
