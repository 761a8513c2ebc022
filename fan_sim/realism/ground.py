"""Ground textures made by code and the sun's light with passing clouds (docs/realism.md,
*Light and ground*). No downloaded assets: every texture is seeded noise.

Textures are multi-scale value noise (random grids at several sizes, each upsampled
bilinearly and summed with weights, as in fractal noise) mapped onto a palette, so the
ground has structure at the scale of a few pixels (gravel, grass blades) and of metres
(patches, wear). `tile_m` metres of ground show one texture tile; the tile repeats.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
import numpy.typing as npt
from pydantic import Field, StrictBool, StrictFloat, StrictInt

from fan_core.config import StrictModel

GroundType = Literal["checker", "grass", "asphalt", "gravel"]
Rgb = tuple[float, float, float]
UInt8Image = npt.NDArray[np.uint8]
_Unit = Annotated[StrictFloat, Field(ge=0.0, le=1.0)]


class GroundSection(StrictModel):
    """`[world.ground]`: the ground's texture."""

    type: GroundType = Field(
        "checker", description="`checker` (the default look), or a texture made by code: "
        "`grass`, `asphalt`, `gravel`")
    tile_m: StrictFloat = Field(8.0, ge=1.0, le=100.0,
                          description="metres of ground one texture tile covers")
    resolution_px: StrictInt = Field(512, ge=64, le=4096,
                               description="texture tile size in pixels (square)")
    lines: StrictBool = Field(False, description="painted white lane lines across each tile")


class LightSection(StrictModel):
    """`[world.light]`: the sun, the ambient light, and a cloud that dims the sun."""

    azimuth_deg: StrictFloat = Field(
        135.0, ge=-360.0, le=360.0,
        description="where the sun is, ENU (0 = in the east, 90 = in the north)")
    elevation_deg: StrictFloat = Field(60.0, ge=5.0, le=90.0, description="sun above the horizon")
    intensity: StrictFloat = Field(0.8, ge=0.0, le=2.0, description="sun's diffuse strength")
    color: tuple[_Unit, _Unit, _Unit] = Field(
        (1.0, 0.97, 0.90), description="sun's colour, [r, g, b] 0..1")
    ambient: StrictFloat = Field(0.35, ge=0.0, le=1.0, description="light from the whole sky")
    cloud_depth: StrictFloat = Field(
        0.0, ge=0.0, le=1.0,
        description="how much a passing cloud dims the sun at its thickest; 0 = clear sky")
    cloud_period_s: StrictFloat = Field(
        20.0, ge=1.0, le=3600.0, description="typical time between clouds")

    def direction(self) -> tuple[float, float, float]:
        """The direction the sunlight travels (towards the ground), world ENU."""
        az, el = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        return (-math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az), -math.sin(el))


class CloudCover:
    """Share of the sun's light that gets through at time t, in [1 - depth, 1]: smooth,
    seeded, a sum of three slow waves with random phases squashed so that clear sky is
    the common case and clouds pass now and then."""

    def __init__(self, depth: float, period_s: float, seed: int) -> None:
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x434C4F55]))
        self.depth = depth
        self._freqs = 2.0 * math.pi / period_s * np.array([1.0, 1.7, 2.9])
        self._phases = rng.uniform(0.0, 2.0 * math.pi, 3)

    def transmission(self, t: float) -> float:
        wave = float(np.sum(np.sin(self._freqs * t + self._phases))) / 3.0  # -1..1
        cloud = max(0.0, wave) ** 2 * 4.0  # 0 half of the time, up to 1 under a cloud
        return 1.0 - self.depth * min(cloud, 1.0)


def _value_noise(rng: np.random.Generator, size: int, cells: int) -> npt.NDArray[np.float64]:
    """(size, size) noise in 0..1 from a random `cells` x `cells` grid, upsampled
    bilinearly; it tiles seamlessly (the grid wraps)."""
    grid = rng.random((cells, cells))
    coords = np.arange(size) * cells / size
    i0 = np.floor(coords).astype(int)
    f = coords - i0
    f = f * f * (3.0 - 2.0 * f)  # smoothstep: no creases at the grid lines
    i1 = (i0 + 1) % cells
    rows0, rows1 = grid[i0], grid[i1]
    top = rows0[:, i0] * (1 - f)[None, :] + rows0[:, i1] * f[None, :]
    bottom = rows1[:, i0] * (1 - f)[None, :] + rows1[:, i1] * f[None, :]
    return np.asarray(top * (1 - f)[:, None] + bottom * f[:, None])


def fractal_noise(rng: np.random.Generator, size: int, octaves: list[tuple[int, float]]
                  ) -> npt.NDArray[np.float64]:
    """Weighted sum of value noise at several grid sizes ((cells, weight), ...), 0..1."""
    total = sum(w for _, w in octaves)
    out = np.zeros((size, size))
    for cells, weight in octaves:
        out += weight * _value_noise(rng, size, min(cells, size))
    return out / total


# Palettes: colour at noise 0 and at noise 1, per type (a blend between them), and the
# octaves (grid cells per tile, weight): coarse patches, medium texture, fine grain.
_PALETTES: dict[str, tuple[Rgb, Rgb, list[tuple[int, float]]]] = {
    "grass": ((0.20, 0.30, 0.12), (0.42, 0.52, 0.24), [(4, 1.0), (32, 0.6), (256, 0.8)]),
    "asphalt": ((0.16, 0.16, 0.17), (0.36, 0.36, 0.37), [(3, 0.6), (64, 0.3), (512, 1.0)]),
    "gravel": ((0.38, 0.35, 0.31), (0.66, 0.62, 0.56), [(6, 0.5), (128, 0.7), (512, 1.2)]),
}


def ground_texture(section: GroundSection, seed: int) -> UInt8Image:
    """(N, N, 3) uint8 RGB tile of the ground `section` asks for (not `checker`)."""
    if section.type == "checker":
        raise ValueError("the checker ground is MuJoCo's builtin texture (scenes/arena.xml), "
                         "not one made here")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x47524E44]))
    n = section.resolution_px
    low, high, octaves = _PALETTES[section.type]
    noise = fractal_noise(rng, n, octaves)
    # Stretch to the full palette: the sum of octaves clusters around 0.5.
    noise = np.clip((noise - noise.mean()) / (4.0 * noise.std() + 1e-9) + 0.5, 0.0, 1.0)
    rgb = np.array(low)[None, None, :] * (1 - noise[..., None]) + \
        np.array(high)[None, None, :] * noise[..., None]
    if section.lines:
        rgb = _paint_lines(rgb, section, rng)
    return np.asarray(np.clip(rgb * 255.0 + 0.5, 0, 255), dtype=np.uint8)


def _paint_lines(rgb: npt.NDArray[np.float64], section: GroundSection,
                 rng: np.random.Generator) -> npt.NDArray[np.float64]:
    """Two 12 cm white lines across the tile (along x), worn in places."""
    n = rgb.shape[0]
    px_per_m = n / section.tile_m
    width = max(1, round(0.12 * px_per_m))
    wear = fractal_noise(rng, n, [(16, 1.0), (128, 0.5)])
    paint = np.array([0.88, 0.88, 0.84])
    for row in (n // 4, 3 * n // 4):
        band = slice(row - width // 2, row - width // 2 + width)
        keep = (wear[band] > 0.25)[..., None]
        rgb[band] = np.where(keep, paint, rgb[band])
    return rgb
