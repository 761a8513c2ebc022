"""Scenario files: the shipped ones are valid and do what they promise; bad ones are
rejected with a message that names the file, the field and what is allowed."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fan_sim.paths import SCENARIOS_ENV
from fan_sim.scenario import (
    DEFAULT_SCENARIO,
    ScenarioError,
    available_scenarios,
    load_scenario,
)
from fan_sim.scene import tunnel_box
from fan_sim.targets.motion import PathTrajectory, make_trajectory

MINIMAL = """
[scenario]
name = "mini"
duration_s = 10.0

[[targets]]
name = "car"
kind = "rc_car"
[targets.motion]
type = "path"
waypoints = [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]]
speed_mps = 1.0

[vehicle]
start = [0.0, -1.0]

[[tunnels]]
name = "tunnel"
position = [1.0, 0.0]

[perception]
target_label = "car"
[[perception.queries]]
label = "car"
kind = "click"
on = "car"
"""


def write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def error_of(tmp_path: Path, text: str) -> str:
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message  # every error names the file
    return message


def test_every_shipped_scenario_loads() -> None:
    names = available_scenarios()
    assert {"rc_car", "drone", "brick"} <= set(names)
    for name in names:
        sc = load_scenario(name)
        assert sc.scenario.name == name
        assert sc.source is not None and sc.source.name == f"{name}.toml"
        cfg = sc.follower_config()
        assert cfg.perception.target_label in [q.label for q in cfg.perception.queries]


def test_default_scenario_is_the_rc_car_experiment() -> None:
    """The car loops at ~1 m/s for >= 60 s and its centre is inside the tunnel exactly
    twice during the scenario."""
    assert DEFAULT_SCENARIO == "rc_car"
    sc = load_scenario()
    car = sc.target(sc.target_name)
    assert car.kind == "rc_car"
    traj = make_trajectory(car, sc.scenario.seed, 0)
    assert isinstance(traj, PathTrajectory)
    dt = 0.05
    times = np.arange(0.0, sc.scenario.duration_s + dt / 2, dt)
    poses = np.array([traj.pose(float(t)) for t in times])
    speeds = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1) / dt
    moving = speeds > 0.05
    assert moving.sum() * dt >= 60.0
    cruise = speeds[moving & (times[1:] > car.motion.start_s + 2.0)]
    assert abs(np.median(cruise) - 1.0) < 0.05 and cruise.max() < 1.1
    boxes = [tunnel_box(t) for t in sc.tunnels]
    inside = np.array([any(b.contains(x, y, 0.08) for b in boxes) for x, y, *_ in poses])
    entries = np.flatnonzero(np.diff(inside.astype(int)) == 1)
    exits = np.flatnonzero(np.diff(inside.astype(int)) == -1)
    assert len(entries) == 2 and len(exits) == 2
    # Both passes end with time left to re-acquire the car before the end.
    assert times[exits[-1]] < sc.scenario.duration_s - 5.0


def test_name_or_path_and_env_override(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write(tmp_path, MINIMAL, "mini.toml")
    assert load_scenario(path).scenario.name == "mini"
    assert load_scenario(str(path)).scenario.name == "mini"
    monkeypatch.setenv(SCENARIOS_ENV, str(tmp_path))
    assert load_scenario("mini").scenario.name == "mini"


def test_file_not_found_lists_the_available_names() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("rc_carr")
    message = str(info.value)
    assert "'rc_carr' not found" in message and "rc_car.toml" not in message.split(";")[-1]
    assert "rc_car" in message and "brick" in message
    with pytest.raises(ScenarioError, match="nowhere.toml not found"):
        load_scenario("/tmp/nowhere.toml")


def test_missing_field(tmp_path: Path) -> None:
    message = error_of(tmp_path, MINIMAL.replace("duration_s = 10.0\n", ""))
    assert "scenario.duration_s: required field is missing" in message


def test_wrong_type(tmp_path: Path) -> None:
    message = error_of(tmp_path, MINIMAL.replace("speed_mps = 1.0", 'speed_mps = "fast"'))
    assert "targets[0].motion.speed_mps" in message
    assert "valid number" in message and "'fast'" in message


def test_out_of_range_says_what_is_allowed(tmp_path: Path) -> None:
    text = MINIMAL.replace("[[targets]]", "[world]\nphysics_rate_hz = 100.0\n\n[[targets]]")
    message = error_of(tmp_path, text)
    assert "world.physics_rate_hz" in message and "greater than or equal to 250" in message


def test_unknown_field_is_a_typo(tmp_path: Path) -> None:
    message = error_of(tmp_path, MINIMAL.replace("speed_mps = 1.0", "sped_mps = 1.0"))
    assert "targets[0].motion.sped_mps: unknown field" in message


def test_unknown_motion_type(tmp_path: Path) -> None:
    message = error_of(tmp_path, MINIMAL.replace('type = "path"', 'type = "teleport"'))
    assert "targets[0].motion" in message and "still, path, bursts" in message


def test_unknown_target_in_query(tmp_path: Path) -> None:
    message = error_of(tmp_path, MINIMAL.replace('on = "car"', 'on = "carr"'))
    assert "on = 'carr' names no object" in message and "'car'" in message
    assert "'tunnel'" in message


def test_unknown_followed_target(tmp_path: Path) -> None:
    text = MINIMAL.replace('duration_s = 10.0', 'duration_s = 10.0\ntarget = "truck"')
    message = error_of(tmp_path, text)
    assert "scenario.target 'truck' is not a target" in message and "['car']" in message


def test_unknown_perception_target_label(tmp_path: Path) -> None:
    message = error_of(tmp_path, MINIMAL.replace('target_label = "car"', 'target_label = "cat"'))
    assert "perception" in message and "'cat' is not among the query labels" in message


def test_target_query_must_click_on_the_followed_target(tmp_path: Path) -> None:
    text = MINIMAL.replace('on = "car"', 'on = "tunnel"')
    message = error_of(tmp_path, text)
    assert "clicks on 'tunnel'" in message and "followed target is 'car'" in message


def test_duplicate_names(tmp_path: Path) -> None:
    message = error_of(tmp_path, MINIMAL.replace('name = "tunnel"', 'name = "car"'))
    assert "repeated: ['car']" in message


def test_drone_must_fly_below_the_follower(tmp_path: Path) -> None:
    text = MINIMAL.replace('kind = "rc_car"', 'kind = "drone"').replace(
        "speed_mps = 1.0", "speed_mps = 1.0\nheight_m = 3.8")
    message = error_of(tmp_path, text)
    assert "flies up to 3.8 m" in message and "altitude 4.0 m" in message


@pytest.mark.parametrize(("obstacle", "message"), [
    # The fuzz test's mutant (twin_crossing): a 10 m wide tunnel whose roof covers the start.
    ('[[tunnels]]\nname = "wide"\nposition = [0.0, -1.8]\ninner_width_m = 10.0',
     "lies under the tunnel 'wide'"),
    ('[[occluders]]\ntype = "tree"\nname = "oak"\nposition = [0.3, -1.0]',
     "lies under the tree 'oak'"),
    ('[[occluders]]\ntype = "bridge"\nname = "deck"\nposition = [0.0, 0.0]\n'
     'width_m = 1.8', "lies 0.10 m from the bridge 'deck'"),
    ('[[distractors]]\nname = "crate"\nshape = "box"\nposition = [0.0, -0.7]',
     "lies 0.15 m from the distractor 'crate'"),
])
def test_vehicle_must_start_clear_of_what_would_block_its_climb(
        tmp_path: Path, obstacle: str, message: str) -> None:
    text = error_of(tmp_path, MINIMAL + obstacle + "\n")
    assert "vehicle.start [0.0, -1.0] " + message in text
    assert "move [vehicle] start" in text


@pytest.mark.parametrize("obstacle", [
    # 0.21 m beside the start, beyond the vehicle's frame (a box to land on: test_vehicle).
    '[[occluders]]\ntype = "box"\nname = "crate"\nposition = [0.71, -1.0]',
    # Over the start but above the vehicle's altitude (4 m): it climbs and flies below.
    '[[occluders]]\ntype = "box"\nname = "roof"\nposition = [0.0, -1.0]\n'
    'size = [3.0, 3.0, 0.2]\nelevation_m = 4.5',
])
def test_an_obstacle_clear_of_the_climb_is_allowed(tmp_path: Path, obstacle: str) -> None:
    assert load_scenario(write(tmp_path, MINIMAL + obstacle + "\n")).vehicle.start == (0.0, -1.0)


def test_bad_toml_gives_the_line(tmp_path: Path) -> None:
    message = error_of(tmp_path, MINIMAL.replace("duration_s = 10.0", "duration_s = "))
    assert "not valid TOML" in message and "line" in message


def test_errors_are_collected_not_first_only(tmp_path: Path) -> None:
    text = MINIMAL.replace("duration_s = 10.0\n", "").replace("speed_mps = 1.0", "speed_mps = -1")
    message = error_of(tmp_path, text)
    assert "2 problem(s)" in message
    assert "scenario.duration_s" in message and "targets[0].motion.speed_mps" in message


def test_bursts_validation(tmp_path: Path) -> None:
    text = MINIMAL.replace("""type = "path"
waypoints = [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]]
speed_mps = 1.0""", """type = "bursts"
start = [5.0, 5.0]
area = [-1.0, -1.0, 1.0, 1.0]""")
    message = error_of(tmp_path, text)
    assert "start [5.0, 5.0] lies outside area" in message


def test_vehicle_yaw_is_degrees() -> None:
    sc = load_scenario()
    assert math.isclose(sc.vehicle.yaw_deg, 90.0)
