"""Ground textures made by code, the sun's light and passing clouds; the default look
is today's."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from fan_sim.builders import scenario_from_targets, still_target
from fan_sim.realism.ground import CloudCover, GroundSection, LightSection, ground_texture
from fan_sim.scene import build_model
from fan_sim.world import World

BRICK = still_target("brick", "brick", [0.0, 0.0])


def test_default_world_keeps_the_checker_ground_and_fixed_light() -> None:
    plain = build_model(scenario_from_targets([BRICK]))[0]
    textured = build_model(scenario_from_targets(
        [BRICK], world={"ground": {"type": "grass"}, "light": {}}))[0]
    assert plain.tex_width[0] == 256  # MuJoCo's builtin checker of scenes/arena.xml
    np.testing.assert_allclose(plain.light_dir[0], np.array([-0.3, 0.2, -1]) / math.sqrt(1.13))
    np.testing.assert_allclose(plain.vis.headlight.diffuse, [0.3, 0.3, 0.3])
    assert textured.tex_width[0] == 512
    assert not np.array_equal(plain.light_dir[0], textured.light_dir[0])


@pytest.mark.parametrize("kind", ["grass", "asphalt", "gravel"])
def test_ground_texture_has_structure_at_several_scales_and_is_seeded(kind: str) -> None:
    section = GroundSection(type=kind, resolution_px=256)  # type: ignore[arg-type]
    a, b, c = ground_texture(section, 1), ground_texture(section, 1), ground_texture(section, 2)
    assert a.shape == (256, 256, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert np.abs(a.astype(int) - c.astype(int)).mean() > 5
    grey = a.astype(float).mean(axis=2)
    fine = grey - (np.roll(grey, 1, 0) + np.roll(grey, -1, 0) + np.roll(grey, 1, 1)
                   + np.roll(grey, -1, 1)) / 4  # pixel-scale grain
    coarse = grey.reshape(8, 32, 8, 32).mean(axis=(1, 3))  # 1 m patches on an 8 m tile
    assert fine.std() > 1.0
    assert coarse.std() > 2.0


def test_painted_lines_are_bright_bands() -> None:
    section = GroundSection(type="asphalt", resolution_px=256, lines=True, tile_m=8.0)
    img = ground_texture(section, 0).astype(float).mean(axis=2)
    line_rows, road = img[63:65].mean(), img[100:150].mean()
    assert line_rows > road + 80


def test_sun_direction_from_azimuth_and_elevation() -> None:
    d = LightSection(azimuth_deg=90.0, elevation_deg=30.0).direction()
    np.testing.assert_allclose(d, [0.0, -math.cos(math.radians(30)), -0.5], atol=1e-12)


def test_clouds_dim_the_sun_within_depth_and_are_seeded() -> None:
    ts = np.arange(0.0, 600.0, 0.5)
    a = [CloudCover(0.6, 20.0, 3).transmission(t) for t in ts]
    b = [CloudCover(0.6, 20.0, 3).transmission(t) for t in ts]
    c = [CloudCover(0.6, 20.0, 4).transmission(t) for t in ts]
    assert a == b and a != c
    assert min(a) >= 0.4 - 1e-12 and max(a) == 1.0
    assert min(a) < 0.55  # a thick cloud passes within 10 minutes
    assert 0.3 < np.mean(np.array(a) == 1.0) < 0.8  # clear sky part of the time


def _brightness(world: dict[str, Any], t: float) -> float:
    sc = scenario_from_targets([BRICK], world=world)
    with World(sc, external_motors=True, segmentation=False) as w:
        w.place_vehicle((3.0, 3.0, 4.0))
        w.set_stepper(None)
        w.data.time = t
        w._synced_step = -1  # noqa: SLF001 - jump in time for the test only
        return float(w.render().frame.image.mean())


def test_a_cloud_darkens_the_image() -> None:
    cover = CloudCover(0.8, 20.0, 0)
    ts = np.arange(0.0, 60.0, 0.25)
    trans = [cover.transmission(t) for t in ts]
    clear, cloudy = float(ts[int(np.argmax(trans))]), float(ts[int(np.argmin(trans))])
    world = {"light": {"cloud_depth": 0.8, "cloud_period_s": 20.0}}
    assert _brightness(world, cloudy) < 0.8 * _brightness(world, clear)
