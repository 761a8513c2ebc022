"""Occluders: trees, bridges, boxes and raised tubes hide what is under / in them."""

from __future__ import annotations

from typing import Any

import pytest

from fan_sim.builders import scenario_from_targets, still_target
from fan_sim.scenario import ScenarioError
from fan_sim.world import World


def _seen(target: dict[str, Any], occluders: list[dict[str, Any]],
          camera_height: float = 5.0) -> tuple[int, bool]:
    """(visible pixels, occluded) of the target from straight above it."""
    sc = scenario_from_targets([target], occluders=occluders,
                               vehicle={"altitude_m": 6.0, "start": CLEAR})
    with World(sc, external_motors=True) as w:
        p = w.target_pose(target["name"]).position
        w.place_vehicle((float(p[0]), float(p[1]), camera_height))
        t = w.render().truth_of(target["name"])
    assert t.pixel_count is not None
    return t.pixel_count, t.occluded


CAR = still_target("car", "rc_car", [1.0, 0.5], yaw_deg=90.0)
CLEAR = [-8.0, -8.0]  # the vehicle's start, clear of the objects (the tests place it)


@pytest.mark.parametrize("occluder", [
    {"name": "oak", "type": "tree", "position": [1.0, 0.5], "height_m": 3.0,
     "canopy_radius_m": 1.0},
    {"name": "bridge", "type": "bridge", "position": [1.0, 0.5], "length_m": 3.0,
     "width_m": 1.5, "clearance_m": 0.6},
    {"name": "roof", "type": "box", "position": [1.0, 0.5], "size": [1.5, 1.5, 0.1],
     "elevation_m": 1.5},
])
def test_a_target_under_an_occluder_is_hidden(occluder: dict[str, Any]) -> None:
    open_sky, _ = _seen(CAR, [])
    under, _ = _seen(CAR, [occluder])
    beside, _ = _seen(CAR, [{**occluder, "position": [6.0, 6.0]}])
    assert open_sky > 100
    assert under == 0
    assert beside == open_sky  # nothing else changed


def test_a_drone_in_a_raised_tube_is_occluded_and_out_of_it_is_not() -> None:
    drone = still_target("d", "drone", [0.0, 0.0, 1.5])
    tube = {"name": "tube", "type": "tube", "position": [0.0, 0.0], "length_m": 3.0,
            "inner_width_m": 1.0, "inner_height_m": 0.8, "elevation_m": 1.1}
    pixels, occluded = _seen(drone, [tube])
    assert pixels == 0 and occluded
    above = still_target("d", "drone", [0.0, 0.0, 2.5])
    pixels, occluded = _seen(above, [tube])
    assert pixels > 100 and not occluded
    beside = still_target("d", "drone", [0.0, 2.0, 1.5])
    assert not _seen(beside, [tube])[1]


def test_occluders_are_world_objects() -> None:
    sc = scenario_from_targets([CAR], occluders=[
        {"name": "oak", "type": "tree", "position": [0.0, 0.0]},
        {"name": "span", "type": "bridge", "position": [3.0, 0.0], "yaw_deg": 90.0}],
        vehicle={"start": CLEAR})
    with World(sc, external_motors=True) as w:
        w.place_vehicle((1.5, 0.0, 8.0))
        assert w.project_box("oak") is not None
        centre = w.target_center("span")
        assert centre[2] == pytest.approx((0.8 + 0.1) / 2, abs=1e-6)  # deck top 0.9 m


@pytest.mark.parametrize(("occluder", "message"), [
    ({"name": "x", "type": "hedge", "position": [0, 0]}, r"occluders\[0\]: occluder type"),
    ({"name": "x", "type": "tree", "position": [0, 0], "height_m": 1.0,
      "canopy_depth_m": 1.5}, r"occluders\[0\]: canopy_depth_m"),
    ({"name": "car", "type": "box", "position": [0, 0]}, "repeated: \\['car'\\]"),
    ({"name": "x", "type": "box", "position": [0, 0], "size": [1, 0, 1]},
     r"occluders\[0\]\.size\[1\]"),
])
def test_bad_occluder_is_reported(occluder: dict[str, Any], message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        scenario_from_targets([CAR], occluders=[occluder])
