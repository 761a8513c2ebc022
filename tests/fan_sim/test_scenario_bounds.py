"""Every numeric scenario field is strict, finite and bounded at load (issue 9 item 10):
the values that used to pass `fan check` and then hang or crash the run are refused,
each with the file, the field and what is allowed."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from pydantic import BaseModel

from fan_core.config import StrictModel
from fan_sim.paths import scenarios_dir
from fan_sim.scenario import Scenario, ScenarioError, load_scenario
from fan_testing.models import all_models, lax_scalars, unbounded_numbers


def rc_car() -> dict[str, Any]:
    return tomllib.loads((scenarios_dir() / "rc_car.toml").read_text(encoding="utf-8"))


def load(tmp_path: Path, data: dict[str, Any]) -> Scenario:
    path = tmp_path / "mutant.toml"
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return load_scenario(path)


def refusal(tmp_path: Path, data: dict[str, Any]) -> str:
    with pytest.raises(ScenarioError) as info:
        load(tmp_path, data)
    message = str(info.value)
    assert str(tmp_path / "mutant.toml") in message
    return message


@pytest.mark.parametrize("model", [m for m in all_models(StrictModel)
                                   if m.__module__ == "fan_sim.scenario"],
                         ids=lambda m: m.__name__)
def test_every_number_is_strict_and_bounded(model: type[BaseModel]) -> None:
    assert lax_scalars(model) == []
    assert unbounded_numbers(model) == []


def _set(data: dict[str, Any], path: tuple[Any, ...], value: Any) -> None:
    for key in path[:-1]:
        data = data.setdefault(key, {}) if isinstance(data, dict) else data[key]
    data[path[-1]] = value


# (path, value, the message naming the field and what is allowed)
REFUSED = [
    (("vehicle", "start", 0), math.nan, "vehicle.start[0]: Input should be a finite number"),
    (("vehicle", "start", 1), 1e12, "vehicle.start[1]: Input should be less than or equal "
                                    "to 1000"),
    (("tunnels", 0, "position", 0), math.nan, "tunnels[0].position[0]: Input should be a "
                                              "finite number"),
    (("tunnels", 0, "yaw_deg"), 1e300, "tunnels[0].yaw_deg: Input should be less than or "
                                       "equal to 360"),
    (("camera", "rate_hz"), 1e-9, "camera.rate_hz: Input should be greater than or equal "
                                  "to 1"),
    (("targets", 0, "motion", "waypoints", 2, 0), math.inf, "targets[0].motion.waypoints[2]"
                                                            "[0]: Input should be a finite"),
    (("targets", 0, "motion", "waypoints", 2, 1), 1e300, "targets[0].motion.waypoints[2][1]:"
                                                         " Input should be less than or equal"),
    (("targets", 0, "motion", "start_s"), math.inf, "targets[0].motion.start_s: Input should "
                                                    "be a finite number"),
    (("servo", "kp"), math.nan, "servo.kp: Input should be a finite number"),
    (("servo", "max_speed_mps"), math.inf, "servo.max_speed_mps: Input should be a finite"),
    (("tracking", "gate_scale"), math.inf, "tracking.gate_scale: Input should be a finite"),
    (("camera", "width"), "320", "camera.width: Input should be a valid integer (got '320')"),
    (("world", "shadows"), "yes", "world.shadows: Input should be a valid boolean (got 'yes')"),
    (("servo", "kp"), True, "servo.kp: Input should be a valid number (got True)"),
    (("scenario", "seed"), -1, "scenario.seed: Input should be greater than or equal to 0"),
    (("targets", 0, "motion", "waypoints", 0), [0.0, 0.0, -2.0],
     "targets[0].motion.waypoints[0]: the z of a point is 0..100 m"),
    (("perception", "queries", 2, "pixel"), [400.0, 10.0],
     "pixel [400.0, 10.0] lies outside the 320x240 camera image"),
    (("perception", "queries", 2), {"label": "ground", "kind": "box",
                                    "box": [300.0, 10.0, 330.0, 20.0]},
     "box [300.0, 10.0, 330.0, 20.0] lies outside the 320x240 camera image"),
    (("perception", "queries", 2), {"label": "ground", "kind": "box",
                                    "box": [50.0, 50.0, 40.0, 60.0]},
     "box [50.0, 50.0, 40.0, 60.0] must be [x0, y0, x1, y1] with x0 < x1 and y0 < y1"),
    (("vehicle", "altitude_m"), 100.0, "takeoff_speed_mps 1.5 m/s covers altitude_m 100.0 m "
                                       "in 67 s; at most 20 s"),
    (("vehicle", "land_speed_mps"), 0.01, "land_speed_mps 0.01 m/s covers altitude_m 4.0 m "
                                          "in 350 s"),
]


@pytest.mark.parametrize(("path", "value", "expected"), REFUSED,
                         ids=[".".join(map(str, p)) + f"={v!r}" for p, v, _ in REFUSED])
def test_bad_values_are_refused_naming_the_field(tmp_path: Path, path: tuple[Any, ...],
                                                 value: Any, expected: str) -> None:
    data = rc_car()
    _set(data, path, value)
    assert expected in refusal(tmp_path, data)


def test_a_path_too_long_to_resample_is_refused(tmp_path: Path) -> None:
    data = rc_car()
    data["targets"][0]["motion"]["waypoints"] = [[-1000.0, -1000.0], [1000.0, -1000.0],
                                                 [1000.0, 1000.0], [-1000.0, 1000.0]] * 2
    message = refusal(tmp_path, data)
    assert "the path through the waypoints is 16000 m long; at most 10000 m" in message


def test_values_at_the_bounds_load(tmp_path: Path) -> None:
    data = rc_car()
    data["vehicle"].update(start=[1000, -1000], altitude_m=50.0, takeoff_speed_mps=5.0,
                           land_speed_mps=3.0, yaw_deg=-360)
    data["camera"]["rate_hz"] = 1
    sc = load(tmp_path, data)
    assert sc.vehicle.start == (1000.0, -1000.0) and sc.camera.rate_hz == 1.0
