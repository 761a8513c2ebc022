"""Synthetic top-down scenes shared by the perception tests (fan_testing.synthetic)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from fan_core.config import QuerySpec
from fan_core.types import BoolArray, ImageU8
from fan_testing.synthetic import Blob, ground_texture, render

H, W = 240, 320
RED = (200, 40, 40)
BLUE = (40, 60, 200)
ORANGE = (230, 130, 40)
TUNNEL = Blob("tunnel", (128, 128, 132), (180.0, 120.0), (40.0, 80.0), 0.0, occludes=True)

Scene = Callable[..., tuple[ImageU8, dict[str, BoolArray]]]


@pytest.fixture(scope="session")
def ground() -> ImageU8:
    return ground_texture(H, W, seed=3)


@pytest.fixture(scope="session")
def scene(ground: ImageU8) -> Scene:
    """scene(car_x=..., car_y=..., extra=[...], tunnel=True) -> (image, visible masks)."""

    def make(car_x: float | None = 60.0, car_y: float = 120.0, angle: float = 0.0,
             extra: tuple[Blob, ...] = (), tunnel: bool = True, car_rgb=RED
             ) -> tuple[ImageU8, dict[str, BoolArray]]:
        blobs: list[Blob] = []
        if car_x is not None:
            blobs.append(Blob("car", car_rgb, (car_x, car_y), (24.0, 12.0), angle))
        blobs.extend(extra)
        if tunnel:
            blobs.append(TUNNEL)
        image, masks = render(blobs, ground=ground)
        masks.setdefault("car", np.zeros((H, W), dtype=bool))
        return image, masks

    return make


@pytest.fixture
def click_specs() -> tuple[QuerySpec, ...]:
    """Target (the car at its default place), ground and tunnel, as clicks."""
    return (QuerySpec(label="target", kind="click", pixel=(60.0, 120.0)),
            QuerySpec(label="ground", kind="click", pixel=(30.0, 30.0)),
            QuerySpec(label="tunnel", kind="click", pixel=(180.0, 120.0)))
