"""Queries: labelled descriptors of what to find (the target) and what to ignore.

A click, a box, an example image with a mask, or a text each become one L2-normalised
descriptor in the backend's space. Several labelled queries at once (the target plus
environment queries such as "ground" and "tunnel") let the detectors take the argmax
over labels, which cuts false positives far more than a threshold alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from fan_core.config import QuerySpec
from fan_core.perception.descriptors.base import (
    DescriptorBackend,
    DescriptorMap,
    F32Array,
    normalize,
)
from fan_core.perception.segmentation.base import Segmenter
from fan_core.types import BoolArray, ImageU8


@dataclass(frozen=True)
class QuerySet:
    """m labelled query descriptors (m, d), L2-normalised, and which label is the target."""

    labels: tuple[str, ...]
    vectors: F32Array
    target_label: str

    def __post_init__(self) -> None:
        vectors = np.atleast_2d(np.asarray(self.vectors, dtype=np.float32))
        if vectors.shape[0] != len(self.labels):
            raise ValueError(
                f"QuerySet: {len(self.labels)} labels but {vectors.shape[0]} vectors; "
                "give one vector per label"
            )
        if len(set(self.labels)) != len(self.labels):
            raise ValueError(f"QuerySet: labels must be unique, got {list(self.labels)}")
        if self.target_label not in self.labels:
            raise ValueError(
                f"QuerySet: target_label {self.target_label!r} is not among the labels "
                f"{list(self.labels)}"
            )
        if not np.all(np.isfinite(vectors)) or np.any(np.linalg.norm(vectors, axis=1) == 0):
            raise ValueError("QuerySet: every query vector must be finite and non-zero")
        object.__setattr__(self, "labels", tuple(self.labels))
        object.__setattr__(self, "vectors", normalize(vectors))

    @property
    def dim(self) -> int:
        return int(self.vectors.shape[1])

    @property
    def target_index(self) -> int:
        return self.labels.index(self.target_label)

    @property
    def target_vector(self) -> F32Array:
        return self.vectors[self.target_index]

    @property
    def environment_vectors(self) -> F32Array:
        """(m - 1, d): every query except the target's."""
        return np.delete(self.vectors, self.target_index, axis=0)

    def index(self, label: str) -> int:
        if label not in self.labels:
            raise KeyError(f"QuerySet: no query labelled {label!r}; labels are {list(self.labels)}")
        return self.labels.index(label)

    def replace(self, label: str, vector: F32Array) -> QuerySet:
        """A copy with the vector of `label` replaced (e.g. by the re-detection memory)."""
        vectors = self.vectors.copy()
        vectors[self.index(label)] = normalize(np.asarray(vector, dtype=np.float32))
        return QuerySet(self.labels, vectors, self.target_label)

    @classmethod
    def single(cls, vector: F32Array, label: str = "target") -> QuerySet:
        return cls((label,), np.atleast_2d(vector), label)


def encode_queries(
    specs: Sequence[QuerySpec],
    reference_image: ImageU8 | None,
    backend: DescriptorBackend,
    segmenter: Segmenter | None = None,
    *,
    target_label: str | None = None,
    base_dir: Path | None = None,
) -> QuerySet:
    """Turn query specs into a QuerySet.

    click -> the descriptor at the pixel (with a segmenter: pooled over the mask it
    prompts); box -> pooled over the box (with a segmenter: over the mask it prompts inside
    the box); image (+ mask) -> pooled over the mask on the example image; text ->
    backend.describe_text. Specs that share a label are averaged (several examples of one
    object). `target_label` defaults to "target" when present, else the first label.
    Relative image paths are taken relative to `base_dir` when it is given.
    """
    if not specs:
        raise ValueError("encode_queries: no query specs given; give at least the target's")
    ref_map: DescriptorMap | None = None
    if reference_image is not None and any(s.kind in ("click", "box") for s in specs):
        ref_map = backend.describe(reference_image)
    grouped: dict[str, list[F32Array]] = {}
    for spec in specs:
        vector = _encode_one(spec, reference_image, ref_map, backend, segmenter, base_dir)
        grouped.setdefault(spec.label, []).append(vector)
    labels = tuple(grouped)
    vectors = np.stack([normalize(np.mean(grouped[k], axis=0)) for k in labels])
    if target_label is None:
        target_label = "target" if "target" in labels else labels[0]
    return QuerySet(labels, vectors, target_label)


def _encode_one(
    spec: QuerySpec,
    reference_image: ImageU8 | None,
    ref_map: DescriptorMap | None,
    backend: DescriptorBackend,
    segmenter: Segmenter | None,
    base_dir: Path | None,
) -> F32Array:
    if spec.kind == "text":
        if not backend.supports_text:
            raise ValueError(
                f"query {spec.label!r} is a text query ({spec.text!r}) but the descriptor "
                f"backend {backend.name!r} has no text encoder; use descriptor 'clip' or give "
                "a click, box or example image"
            )
        return normalize(backend.describe_text(str(spec.text)))
    if spec.kind == "image":
        return _encode_example(spec, backend, segmenter, base_dir)
    if (spec.kind == "click" and spec.pixel is None) or (spec.kind == "box" and spec.box is None):
        raise ValueError(
            f"query {spec.label!r} ({spec.kind}) names the scene object {spec.on!r} ('on') but "
            "has no pixel coordinates; the simulator resolves 'on' to a "
            f"{'pixel' if spec.kind == 'click' else 'box'} on the reference frame before "
            "encoding (or give 'pixel' / 'box' directly)"
        )
    if reference_image is None or ref_map is None:
        raise ValueError(
            f"query {spec.label!r} is a {spec.kind} on the reference frame, but no reference "
            "image was given; pass the frame the click or box was made on"
        )
    if spec.kind == "click":
        return _encode_click(spec, reference_image, ref_map, segmenter)
    return _encode_box(spec, reference_image, ref_map, segmenter)


# -- clicks and boxes: one home for the query encoder and the pipeline's human prompts --

def check_prompt(what: str, size: tuple[int, int], point: tuple[float, float] | None = None,
                 box: Sequence[float] | np.ndarray | None = None) -> None:
    """Refuse a click outside an image of `size` (h, w), or a box that is empty or whose
    top-left corner lies outside it; `what` names the prompt in the message."""
    big_h, big_w = size
    corners = [] if point is None else [point]
    if box is not None:
        x0, y0, x1, y1 = (float(c) for c in box)
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"{what}: box {tuple(float(c) for c in box)} must have x1 > x0 "
                             f"and y1 > y0")
        corners.append((x0, y0))
    for u, v in corners:
        if not (0 <= u < big_w and 0 <= v < big_h):
            raise ValueError(
                f"{what}: point ({u:.1f}, {v:.1f}) lies outside the image of {big_w}x{big_h}; "
                f"give coordinates in pixels of that image")


def prompt_mask(segmenter: Segmenter, image: ImageU8,
                point: tuple[float, float] | None = None,
                box: Sequence[float] | np.ndarray | None = None) -> BoolArray | None:
    """The segmenter's mask of the object under a click and/or inside a box (cut to the
    box), or None when it finds nothing there (callers then fall back on descriptors)."""
    box_array = None if box is None else np.asarray(box, dtype=float)
    mask = segmenter.segment_prompt(image, point=point, box=box_array)
    if box_array is not None:
        mask = mask & box_to_mask(box_array, *image.shape[:2])
    return mask if mask.any() else None


def _encode_click(
    spec: QuerySpec, image: ImageU8, dmap: DescriptorMap, segmenter: Segmenter | None
) -> F32Array:
    assert spec.pixel is not None
    u, v = spec.pixel
    check_prompt(f"query {spec.label!r}", dmap.image_size, point=(u, v))
    mask = prompt_mask(segmenter, image, point=(u, v)) if segmenter is not None else None
    if mask is not None:
        return dmap.pool(mask)
    return click_descriptor(dmap, u, v)


def snap_target_click(specs: Sequence[QuerySpec], target_label: str, image: ImageU8,
                      backend: DescriptorBackend, fraction: float) -> tuple[QuerySpec, ...]:
    """`specs` with the target's click query (if it has one) moved by `snap_click`, within
    `fraction` of the image's smaller side; the other queries (background, look-alikes)
    are examples of what they show and stay as given."""
    out = tuple(specs)
    hits = [i for i, q in enumerate(out) if q.label == target_label and q.kind == "click"
            and q.pixel is not None]
    if fraction <= 0 or len(hits) != 1:
        return out
    spec = out[hits[0]]
    assert spec.pixel is not None
    check_prompt(f"query {spec.label!r}", image.shape[:2], point=spec.pixel)
    snapped = snap_click(backend.describe(image), *spec.pixel,
                         radius_px=fraction * min(image.shape[:2]))
    if snapped == tuple(spec.pixel):
        return out
    return (*out[:hits[0]], spec.model_copy(update={"pixel": snapped}), *out[hits[0] + 1:])


def snap_click(dmap: DescriptorMap, u: float, v: float, radius_px: float,
               same_cos: float = 0.9, distinct_cos: float = 0.8) -> tuple[float, float]:
    """Where a click meant to land: a click on background next to a small object moves
    onto the object; any other click stays where it is.

    A click made on a live image, or given as a pixel before take-off (the target a few
    pixels across at altitude, the vehicle a few tenths of a metre off where the pixel
    expects it), can miss a small target by a few pixels; the query then describes the
    ground, the whole ground matches it, and the follower tracks a mask whose centroid is
    the image's centre (it moves with the camera). The local background is the mean
    descriptor of the ring between `radius_px` and twice that around the click. A clicked
    cell that resembles it (cos >= `same_cos`) is on background; if a cell within
    `radius_px` differs from it (cos < `distinct_cos`), the click moves to the centre of
    the cell that differs most.
    """
    h, w = dmap.grid_size
    big_h, big_w = dmap.image_size
    cell_v, cell_u = big_h / h, big_w / w
    radius = radius_px / min(cell_u, cell_v)  # in cells
    if radius <= 0:
        return u, v
    row, col = dmap.grid_index(u, v)
    reach = int(np.ceil(2.0 * radius))
    r0, c0 = max(row - reach, 0), max(col - reach, 0)
    feats = dmap.features[r0:row + reach + 1, c0:col + reach + 1]
    rr, cc = np.mgrid[0:feats.shape[0], 0:feats.shape[1]]
    dist = np.hypot(rr + r0 - row, cc + c0 - col)
    ring = (dist > radius) & (dist <= 2.0 * radius)
    disc = dist <= radius
    if not ring.any():
        return u, v
    background = normalize(feats[ring].mean(axis=0))
    if float(dmap.features[row, col] @ background) < same_cos:
        return u, v  # on something that is not the background
    sims = feats[disc] @ background
    k = int(np.argmin(sims))
    if float(sims[k]) >= distinct_cos:
        return u, v  # nothing near stands out
    r, c = rr[disc][k] + r0, cc[disc][k] + c0
    return (float(c) + 0.5) * cell_u, (float(r) + 0.5) * cell_v


def click_descriptor(dmap: DescriptorMap, u: float, v: float, min_cos: float = 0.8) -> F32Array:
    """The paper's click query: the descriptor of the cell under (u, v), averaged with the
    3x3 neighbours that resemble it (cos >= min_cos), so one noisy cell does not decide the
    query while an object edge next to the click does not leak in."""
    row, col = dmap.grid_index(u, v)
    feats = dmap.features
    centre = feats[row, col]
    patch = feats[max(row - 1, 0): row + 2, max(col - 1, 0): col + 2].reshape(-1, dmap.dim)
    keep = patch @ centre >= min_cos
    return normalize(patch[keep].mean(axis=0))


def _encode_box(
    spec: QuerySpec, image: ImageU8, dmap: DescriptorMap, segmenter: Segmenter | None
) -> F32Array:
    assert spec.box is not None
    check_prompt(f"query {spec.label!r}", dmap.image_size, box=spec.box)
    mask = prompt_mask(segmenter, image, box=spec.box) if segmenter is not None else None
    if mask is not None:
        return dmap.pool(mask)
    return dmap.pool(box_to_mask(spec.box, *dmap.image_size))


def box_to_mask(box: Sequence[float] | np.ndarray, height: int, width: int) -> BoolArray:
    """(H, W) mask of the pixels inside an xyxy box (clipped to the image)."""
    x0, y0, x1, y1 = (float(c) for c in box)
    mask = np.zeros((height, width), dtype=bool)
    c0, r0 = max(int(np.floor(x0)), 0), max(int(np.floor(y0)), 0)
    c1, r1 = min(int(np.ceil(x1)), width), min(int(np.ceil(y1)), height)
    mask[r0:r1, c0:c1] = True
    return mask


def _resolve(path: Path, base_dir: Path | None) -> Path:
    return path if path.is_absolute() or base_dir is None else base_dir / path


def load_rgb(path: Path, label: str) -> ImageU8:
    """An image file as RGB uint8, with an error naming the query when it cannot be read."""
    if not path.is_file():
        raise FileNotFoundError(f"query {label!r}: example image {path} does not exist")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"query {label!r}: {path} is not an image OpenCV can read (PNG, JPEG)")
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def _encode_example(spec: QuerySpec, backend: DescriptorBackend, segmenter: Segmenter | None,
                    base_dir: Path | None) -> F32Array:
    assert spec.image is not None
    image = load_rgb(_resolve(spec.image, base_dir), spec.label)
    dmap = backend.describe(image)
    if spec.mask is None:
        found = example_object(image, dmap, segmenter) if segmenter is not None else None
        if found is not None:
            return dmap.pool(found)
        return normalize(dmap.features.reshape(-1, dmap.dim).mean(axis=0))
    mask_path = _resolve(spec.mask, base_dir)
    if not mask_path.is_file():
        raise FileNotFoundError(f"query {spec.label!r}: mask {mask_path} does not exist")
    raw = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
    if raw is None:
        raise ValueError(f"query {spec.label!r}: mask {mask_path} is not a readable image")
    if raw.shape != image.shape[:2]:
        raise ValueError(
            f"query {spec.label!r}: mask {mask_path} is {raw.shape[1]}x{raw.shape[0]} but the "
            f"image is {image.shape[1]}x{image.shape[0]}; they must match"
        )
    mask = raw > 0
    if not mask.any():
        raise ValueError(f"query {spec.label!r}: mask {mask_path} is empty (all zero)")
    return dmap.pool(mask)


def example_object(image: ImageU8, dmap: DescriptorMap, segmenter: Segmenter,
                   same_cos: float = 0.8, uniform_share: float = 0.8) -> BoolArray | None:
    """The object in an example image given without a mask, or None when the image is
    all object (a tight crop).

    A crop with a margin of background around the object: pooled whole, the query is
    as much ground as object, and on a frame it matches a look-alike on the ground
    better than the object. Where the image's border is uniform (`uniform_share` of its
    cells within `same_cos` of their mean), that is the background: the image, its
    border repeated around it, is segmented as a box drawn on the image's edges. The
    mask found counts only where it is unlike that background (a tight crop of a plain
    object is uniform at the border too, and what it finds is the same stuff)."""
    feats = dmap.features
    h, w = dmap.grid_size
    if h < 3 or w < 3:
        return None
    ring = np.ones((h, w), dtype=bool)
    ring[1:-1, 1:-1] = False
    border = normalize(feats[ring].mean(axis=0))
    if float(np.mean(feats[ring] @ border >= same_cos)) < uniform_share:
        return None
    big_h, big_w = image.shape[:2]
    pad = max(8, int(0.25 * max(big_h, big_w)))
    padded = np.asarray(cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_REPLICATE),
                        dtype=np.uint8)
    box = np.array([pad, pad, pad + big_w, pad + big_h], dtype=float)
    mask = segmenter.segment_prompt(padded, box=box)[pad:pad + big_h, pad:pad + big_w]
    if not mask.any() or mask.all() or float(dmap.pool(mask) @ border) >= same_cos:
        return None
    return mask
