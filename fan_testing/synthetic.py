"""Synthetic top-down scenes for perception self-tests and benchmarks (no simulator).

A textured ground, coloured boxes with mild shading (targets, distractors) and a grey
"tunnel" drawn over them, with the exact mask of the visible part of every object.
Deterministic for a given seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from fan_core.types import BoolArray, CameraIntrinsics, Frame, ImageU8

GROUND_RGB = (108, 128, 84)
TUNNEL_RGB = (128, 128, 132)


@dataclass(frozen=True)
class Blob:
    """A rotated rectangle seen from above: centre (u, v) and size (w, h) in pixels."""

    name: str
    rgb: tuple[int, int, int]
    center: tuple[float, float]
    size: tuple[float, float]
    angle_deg: float = 0.0
    occludes: bool = False  # drawn last, over the other blobs (a tunnel roof)


def ground_texture(height: int, width: int, seed: int = 0,
                   rgb: tuple[int, int, int] = GROUND_RGB) -> ImageU8:
    """Grass-like ground: base colour, low-frequency patches and fine grain."""
    rng = np.random.default_rng(seed)
    base = np.asarray(rgb, dtype=np.float32)
    cells = rng.normal(0.0, 1.0, (max(2, height // 24), max(2, width // 24), 3))
    coarse = cv2.resize(cells.astype(np.float32), (width, height),
                        interpolation=cv2.INTER_CUBIC)
    fine = rng.normal(0.0, 1.0, (height, width, 1)).astype(np.float32)
    img = base + 10.0 * coarse + 7.0 * fine
    return np.clip(img, 0, 255).astype(np.uint8)


def blob_mask(blob: Blob, height: int, width: int) -> BoolArray:
    pts = cv2.boxPoints((blob.center, blob.size, blob.angle_deg))
    mask = np.zeros((height, width), dtype=np.uint8)
    cv2.fillPoly(mask, [np.round(pts * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def render(blobs: Sequence[Blob], height: int = 240, width: int = 320, seed: int = 0,
           ground: ImageU8 | None = None) -> tuple[ImageU8, dict[str, BoolArray]]:
    """Image and the visible mask of each blob (occluders drawn after everything else).
    With `ground` given, the image takes its size."""
    if ground is not None:
        height, width = ground.shape[:2]
    img = (ground if ground is not None else ground_texture(height, width, seed)).copy()
    img_f = img.astype(np.float32)
    visible: dict[str, BoolArray] = {}
    ordered = [b for b in blobs if not b.occludes] + [b for b in blobs if b.occludes]
    for blob in ordered:
        mask = blob_mask(blob, height, width)
        ys, xs = np.nonzero(mask)
        # A gentle lightness ramp across the object, as a directional light gives.
        ramp = 1.0 + 0.08 * np.tanh((xs - blob.center[0] + ys - blob.center[1]) /
                                    max(blob.size))
        img_f[ys, xs] = np.asarray(blob.rgb, dtype=np.float32)[None, :] * ramp[:, None]
        for other in visible.values():
            other &= ~mask
        visible[blob.name] = mask
    return np.clip(img_f, 0, 255).astype(np.uint8), visible


def as_frame(image: ImageU8, index: int, rate_hz: float = 30.0, fovy_deg: float = 60.0) -> Frame:
    """A Frame for a synthetic image: timestamp index / rate_hz, pinhole intrinsics."""
    h, w = image.shape[:2]
    return Frame(image, index / rate_hz, CameraIntrinsics.from_fovy(fovy_deg, w, h), index=index)
