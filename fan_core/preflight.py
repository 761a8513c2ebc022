"""Checks on the ground: every input a mission needs is usable before the vehicle arms.

A query that cannot be encoded (a missing or corrupt example image, a click outside the
image) would otherwise be found on the reference frame, after a climb to the follow
altitude. These checks need nothing but the queries, the image size and the folder that
relative paths are taken from, so the simulator and a live vehicle run the same ones.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from fan_core.config import QuerySpec
from fan_core.perception.factory import PerceptionModels


class PreflightError(ValueError):
    """An input of the mission is unusable; str() names it and says how to fix it."""


def resolve_query_path(path: Path, base_dir: Path | None) -> Path:
    """Relative query paths are taken from `base_dir` (the scenario file's folder)."""
    return path if path.is_absolute() or base_dir is None else base_dir / path


def check_queries(queries: Sequence[QuerySpec], image_size: tuple[int, int],
                  base_dir: Path | None, *, object_queries: bool) -> None:
    """Raise PreflightError for the first query that cannot be encoded.

    image_size: (width, height) of the camera's frames.
    object_queries: whether `on = "<object>"` queries can be resolved (the simulator's
    simulated click); on a live camera they cannot.
    """
    for q in queries:
        if q.on is not None:
            if not object_queries:
                raise PreflightError(
                    f"query {q.label!r} clicks on the simulated object {q.on!r}; on a live "
                    f"camera give pixel = [u, v] or box = [x0, y0, x1, y1] on the first frame "
                    f"at altitude, an example image, or a text query")
            continue
        if q.kind == "click" and q.pixel is not None:
            _check_pixel(q, q.pixel, image_size)
        elif q.kind == "box" and q.box is not None:
            _check_box(q, q.box, image_size)
        elif q.kind == "image" and q.image is not None:
            _check_example(q, base_dir)


def check_models(queries: Sequence[QuerySpec], models: PerceptionModels) -> None:
    """Queries that need something of the loaded models (a text encoder for text)."""
    for q in queries:
        if q.kind == "text" and not models.backend.supports_text:
            raise PreflightError(
                f"query {q.label!r} is a text query ({q.text!r}) but the descriptor backend "
                f"{models.backend.name!r} has no text encoder; use descriptor 'clip' or give "
                f"a click, box or example image")


def _check_pixel(q: QuerySpec, pixel: tuple[float, float], size: tuple[int, int]) -> None:
    w, h = size
    u, v = pixel
    if not (math.isfinite(u) and math.isfinite(v) and 0.0 <= u < w and 0.0 <= v < h):
        raise PreflightError(
            f"query {q.label!r}: pixel [{u}, {v}] lies outside the {w}x{h} camera image; "
            f"give 0 <= u < {w} and 0 <= v < {h} (pixels of the reference frame)")


def _check_box(q: QuerySpec, box: tuple[float, float, float, float],
               size: tuple[int, int]) -> None:
    w, h = size
    x0, y0, x1, y1 = box
    if not all(math.isfinite(c) for c in box) or not (x0 < x1 and y0 < y1):
        raise PreflightError(f"query {q.label!r}: box {list(box)} must be finite "
                             f"[x0, y0, x1, y1] with x0 < x1 and y0 < y1")
    if not (0.0 <= x0 and 0.0 <= y0 and x1 <= w and y1 <= h):
        raise PreflightError(
            f"query {q.label!r}: box {list(box)} reaches outside the {w}x{h} camera image; "
            f"keep it within [0, 0, {w}, {h}]")


def _read(path: Path, q: QuerySpec, what: str, flags: int) -> np.ndarray:
    if not path.is_file():
        raise PreflightError(f"query {q.label!r}: {what} {path} does not exist (relative "
                             f"paths are taken from the scenario file's folder)")
    if path.stat().st_size == 0:
        raise PreflightError(f"query {q.label!r}: {what} {path} is an empty file")
    image = cv2.imread(str(path), flags)
    if image is None or image.size == 0:
        raise PreflightError(f"query {q.label!r}: {what} {path} is not an image OpenCV can "
                             f"read (PNG, JPEG); re-export it")
    return image


def _check_example(q: QuerySpec, base_dir: Path | None) -> None:
    assert q.image is not None
    image = _read(resolve_query_path(q.image, base_dir), q, "example image",
                  cv2.IMREAD_COLOR)
    if q.mask is None:
        return
    mask_path = resolve_query_path(q.mask, base_dir)
    mask = _read(mask_path, q, "mask", cv2.IMREAD_GRAYSCALE)
    if mask.shape[:2] != image.shape[:2]:
        raise PreflightError(
            f"query {q.label!r}: mask {mask_path} is {mask.shape[1]}x{mask.shape[0]} but the "
            f"example image is {image.shape[1]}x{image.shape[0]}; they must match")
    if not (mask > 0).any():
        raise PreflightError(f"query {q.label!r}: mask {mask_path} is empty (all zero); "
                             f"mark the object's pixels non-zero")
