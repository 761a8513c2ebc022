"""The weights-free colour descriptor: grid, normalisation, kernel behaviour, errors."""

from __future__ import annotations

import numpy as np
import pytest

from fan_core.perception.descriptors.color import ColorDescriptor


def _flat(rgb: tuple[int, int, int], h: int = 32, w: int = 32) -> np.ndarray:
    return np.full((h, w, 3), rgb, dtype=np.uint8)


def _cos(backend: ColorDescriptor, a: tuple[int, int, int], b: tuple[int, int, int]) -> float:
    fa, fb = backend.describe(_flat(a)), backend.describe(_flat(b))
    return float(fa.features[2, 2] @ fb.features[2, 2])


@pytest.mark.parametrize(("size", "stride", "grid"), [
    ((240, 320), 4, (60, 80)),
    ((480, 640), 4, (120, 160)),
    ((241, 322), 4, (60, 80)),  # not a multiple of the stride
    ((240, 320), 2, (120, 160)),
    ((3, 3), 4, (1, 1)),  # smaller than one cell
])
def test_grid_shape_and_unit_norm(size: tuple[int, int], stride: int, grid: tuple[int, int]
                                  ) -> None:
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (*size, 3), dtype=np.uint8)
    backend = ColorDescriptor(stride=stride)
    dmap = backend.describe(img)
    assert dmap.grid_size == grid
    assert dmap.image_size == size
    assert dmap.dim == backend.dim == 96
    assert dmap.features.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(dmap.features, axis=2), 1.0, atol=1e-5)


def test_deterministic_across_instances() -> None:
    img = np.random.default_rng(1).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    a, b = ColorDescriptor().describe(img), ColorDescriptor().describe(img)
    np.testing.assert_array_equal(a.features, b.features)


@pytest.mark.parametrize(("a", "b"), [
    ((200, 40, 40), (40, 60, 200)),    # red vs blue
    ((200, 40, 40), (108, 128, 84)),   # red vs grass
    ((200, 40, 40), (128, 128, 132)),  # red vs tunnel grey
    ((200, 40, 40), (230, 130, 40)),   # red vs orange
    ((128, 128, 132), (108, 128, 84)),  # tunnel grey vs grass
    ((40, 40, 40), (200, 200, 200)),   # dark vs light grey: lightness counts too
])
def test_distinct_colours_are_dissimilar(a: tuple[int, int, int], b: tuple[int, int, int]
                                         ) -> None:
    assert _cos(ColorDescriptor(), a, b) < 0.3


def test_similarity_falls_with_colour_distance() -> None:
    backend = ColorDescriptor()
    ref = (200, 40, 40)
    sims = [_cos(backend, ref, (200 - 8 * k, 40 + 6 * k, 40 + 4 * k)) for k in range(0, 8)]
    assert sims[0] == pytest.approx(1.0, abs=1e-5)
    assert sims[1] > 0.9  # a slightly different shade (shading) still matches
    assert all(x > y for x, y in zip(sims[:5], sims[1:6], strict=True))  # monotone nearby
    assert sims[-1] < 0.3


def _cell(blocks: list[tuple[int, int, int]]) -> np.ndarray:
    """A 4 x 4 cell made of four 2 x 2 sub-blocks, tiled over 32 x 32 pixels."""
    cell = np.zeros((4, 4, 3), dtype=np.uint8)
    for k, rgb in enumerate(blocks):
        r, c = divmod(k, 2)
        cell[2 * r: 2 * r + 2, 2 * c: 2 * c + 2] = rgb
    return np.tile(cell, (8, 8, 1))


def test_mixed_cells_stay_like_their_parts() -> None:
    """A cell is the mean embedding of its colours, not the kernel of their mean colour."""
    backend = ColorDescriptor()
    red, black, grass = (200, 40, 40), (15, 15, 15), (108, 128, 84)
    vec = lambda img: backend.describe(img).features[3, 3]  # noqa: E731
    r, b, g = vec(_flat(red)), vec(_flat(black)), vec(_flat(grass))
    three_red = vec(_cell([red, red, red, black]))  # a red car cell with a bit of window
    assert float(three_red @ r) > 0.85
    half = vec(_cell([red, grass, red, grass]))  # an edge cell
    assert 0.6 < float(half @ r) < 0.8 and 0.6 < float(half @ g) < 0.8
    assert float(three_red @ g) < 0.3
    # A fine black-white pattern is not the same as flat grey of its mean lightness.
    grey = vec(_flat((128, 128, 128)))
    pattern = vec(_cell([(0, 0, 0), (255, 255, 255), (255, 255, 255), (0, 0, 0)]))
    assert float(pattern @ grey) < 0.3 and float(pattern @ b) > 0.6


@pytest.mark.parametrize(("image", "message"), [
    (np.zeros((10, 10), dtype=np.uint8), "shape"),
    (np.zeros((10, 10, 4), dtype=np.uint8), "shape"),
    (np.zeros((10, 10, 3), dtype=np.float32), "uint8"),
])
def test_bad_images_are_rejected(image: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ColorDescriptor().describe(image)


@pytest.mark.parametrize("kwargs", [{"stride": 0}, {"n_frequencies": 0},
                                    {"sigma_chroma": 0.0}, {"sigma_lightness": -1.0}])
def test_bad_parameters_are_rejected(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="ColorDescriptor"):
        ColorDescriptor(**kwargs)  # type: ignore[arg-type]


def test_no_text_encoder() -> None:
    backend = ColorDescriptor()
    assert not backend.supports_text
    with pytest.raises(NotImplementedError, match="clip"):
        backend.describe_text("a red car")
