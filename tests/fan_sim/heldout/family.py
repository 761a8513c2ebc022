"""A held-out family of scenarios: the classes of issue #10, at settings the shipped
scenarios do not have (other speeds and corner radii, other stop timings, tunnels of
3-8 m and a 7 m wide bridge with a turn after the exit, twins crossing or parked
elsewhere, a 1280x720 camera, altitudes 3-7 m, a flying target). They are not shipped
and not tuned on: they measure how the follower generalises. A second batch adds other
paths (a figure eight, a slalom, a square of straight legs, hard brakes at 3 m/s), other
lenses (40 and 90 degrees), a brick thrown rather than pushed, a drone climbing and
sinking or far below, a twin in convoy, head-on or alongside, a car that stops inside
the tunnel, a tree's canopy, a blue car among a red car and a blue box. A third and a
fourth (docs/tracking.md, *Held out*) add the look-alikes at dusk, a 3.5 m/s car on 4 m
corners, a 12 m tunnel, trees over two corners at 2 m/s and a 3 m/s drone; a fifth the
12 m tunnel turned 45 degrees; a sixth a car that slows down inside a tunnel and twins
parked either side of a tunnel's exit; a seventh the fast drone at other speeds and
depths; an eighth other light (dusk, night, clouds) and ground (asphalt, gravel); a
ninth a drone or a car turning under a tree and a car turning back inside a tunnel; a
tenth a car or a drone that stops while hidden under a tree; an eleventh names the target
by an example image instead of a click (test_heldout.py, `named_by_example`).

    python -m tests.fan_sim.heldout.family [--duration S] [NAME ...]

prints one row per scenario with issue #10's targets (in view >= 0.95 of the visible
time, no false lock, reacquired <= 1.0 s, tracking error mean <= 0.3 m).

Each scenario is built from a shipped one (`load_scenario`) with its fields changed, so
the perception and servo settings are the shipped defaults a new user gets.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

from fan_sim.runner import RunOptions, run_scenario
from fan_sim.scenario import Scenario, load_scenario

BOUNDS = {"target_in_view_fraction": ">= 0.95", "false_lock_frames": 0,
          "tracking_error_mean_m": "<= 0.3"}
TUNNEL_BOUNDS = {"target_in_view_fraction": ">= 0.95", "false_lock_frames": 0,
                 "occlusion_stats": {"count": ">= 1", "reacquired_after_s_max": "<= 1.0"}}


def rounded_rectangle(half_x: float, half_y: float, radius: float,
                      centre: tuple[float, float] = (0.0, 0.0)) -> list[list[float]]:
    """Waypoints of a rounded rectangle (counter-clockwise from the north side's middle):
    each corner an arc of `radius` through three points, as the shipped loops are."""
    cx, cy = centre
    points: list[list[float]] = [[cx, cy + half_y]]
    corners = [(-1, 1, 90.0), (-1, -1, 180.0), (1, -1, 270.0), (1, 1, 0.0)]
    for sx, sy, start in corners:
        ox, oy = cx + sx * (half_x - radius), cy + sy * (half_y - radius)
        for k in range(3):
            a = math.radians(start + 45.0 * k)
            points.append([round(ox + radius * math.cos(a), 3),
                           round(oy + radius * math.sin(a), 3)])
        if (sx, sy) == (-1, -1):
            points.append([cx, cy - half_y])
    return points


def _build(base: str, change: Callable[[dict[str, Any]], None], name: str,
           expect: dict[str, Any]) -> Scenario:
    data = load_scenario(base).model_dump(mode="json")
    data.pop("source", None)
    change(data)
    data["scenario"]["name"] = name
    data["expect"] = expect
    return Scenario.model_validate(data)


def _car_loop(speed: float, radius: float, half_x: float = 4.5, half_y: float = 2.2,
              accel: float = 2.0) -> Callable[[dict[str, Any]], None]:
    def change(d: dict[str, Any]) -> None:
        m = d["targets"][0]["motion"]
        m.update(waypoints=rounded_rectangle(half_x, half_y, radius), speed_mps=speed,
                 accel_mps2=accel, start_s=8.0, speed_profile=None)
        d["vehicle"]["start"] = [0.0, half_y - 1.5]
    return change


def _stop_go(d: dict[str, Any]) -> None:
    m = d["targets"][0]["motion"]
    m["waypoints"] = rounded_rectangle(5.0, 2.5, 1.8)
    m["speed_profile"] = [
        [8.0, 0.0], [8.7, 1.8], [11.0, 1.8], [11.6, 0.0], [12.4, 0.0], [13.6, 3.0],
        [16.0, 3.0], [17.0, 0.0], [19.5, 0.0], [20.5, 2.2], [23.0, 2.2], [23.8, 0.0],
        [24.3, 0.0], [25.5, 2.8], [30.0, 2.8]]
    d["vehicle"]["start"] = [0.0, 1.0]


def _no_tunnel_query(d: dict[str, Any]) -> None:
    """No query clicks on the tunnel (moved out of the first view, or gone)."""
    d["perception"]["queries"] = [q for q in d["perception"]["queries"]
                                  if q.get("on") != "tunnel"]


def _tunnel_then_turn(length: float) -> Callable[[dict[str, Any]], None]:
    """A tunnel of `length` on the south straight of a 12 x 5 m loop, its exit close
    before the corner: the car turns as it comes out."""
    def change(d: dict[str, Any]) -> None:
        m = d["targets"][0]["motion"]
        m.update(waypoints=rounded_rectangle(6.0, 2.5, 1.5), speed_mps=1.2,
                 accel_mps2=1.0, start_s=8.0)
        exit_x = 6.0 - 1.5 - 0.3  # the corner's arc starts 0.3 m after the exit
        d["tunnels"] = [{"name": "tunnel", "position": [exit_x - length / 2, -2.5],
                         "yaw_deg": 0.0, "length_m": length, "inner_width_m": 0.6,
                         "inner_height_m": 0.35}]
        d["vehicle"]["start"] = [0.0, 1.0]
        _no_tunnel_query(d)  # the tunnel is out of the first view
    return change


def _bridge_then_turn(width: float) -> Callable[[dict[str, Any]], None]:
    """A bridge whose deck is `width` wide along the car's path, where the tunnel of
    `_tunnel_then_turn` would be: another occluder, raised 0.8 m, that hides it as long."""
    def change(d: dict[str, Any]) -> None:
        _tunnel_then_turn(width)(d)
        tunnel = d.pop("tunnels")[0]
        d["occluders"] = [{"type": "bridge", "name": "bridge", "position": tunnel["position"],
                           "yaw_deg": 90.0, "length_m": 3.0, "width_m": width,
                           "clearance_m": 0.8}]
    return change


def _twin(where: str) -> Callable[[dict[str, Any]], None]:
    def change(d: dict[str, Any]) -> None:
        if where == "crossing_straight":  # crosses the north straight, no tunnel there
            d["targets"][1]["motion"].update(
                waypoints=[[-2.5, 5.0], [-2.5, 1.8], [-2.5, -0.5]], start_s=8.5)
        elif where == "crossing_corner":  # drives along beside the car, then across
            d["targets"][1]["motion"].update(
                waypoints=[[-7.5, 3.5], [-5.5, 1.0], [-3.5, -1.5]], start_s=11.5)
        elif where == "parked_corner":
            d["targets"] = d["targets"][:1]
            d["distractors"] = [{"name": "twin", "shape": "rc_car",
                                 "position": [-5.2, 0.3], "yaw_deg": 0.0,
                                 "size": [0.3, 0.3, 0.3]}]
        elif where == "parked_entrance":  # beside the tunnel's entrance
            d["targets"] = d["targets"][:1]
            d["distractors"] = [{"name": "twin", "shape": "rc_car",
                                 "position": [0.2, -1.25], "yaw_deg": 0.0,
                                 "size": [0.3, 0.3, 0.3]}]
    return change


def _camera(width: int, height: int) -> Callable[[dict[str, Any]], None]:
    def change(d: dict[str, Any]) -> None:
        d["camera"].update(width=width, height=height)
        d["perception"]["queries"][1]["pixel"] = [width / 2, height / 2]
    return change


def _altitude(alt: float, speed: float = 2.0) -> Callable[[dict[str, Any]], None]:
    def change(d: dict[str, Any]) -> None:
        _car_loop(speed, 1.8)(d)
        d["vehicle"]["altitude_m"] = alt
    return change


def _drone(d: dict[str, Any]) -> None:
    m = d["targets"][0]["motion"]
    m.update(waypoints=[[0.0, -3.5], [4.0, -3.0], [5.0, 0.5], [2.5, 3.5], [-2.0, 3.0],
                        [-5.0, 0.0], [-3.5, -3.0]], speed_mps=2.5, height_m=2.0,
             accel_mps2=2.0)
    d["vehicle"]["altitude_m"] = 5.0
    d["servo"]["target_height_m"] = 2.0


def _path(waypoints: list[list[float]], speed: float, start: list[float],
          interpolation: str = "spline",
          profile: list[list[float]] | None = None) -> Callable[[dict[str, Any]], None]:
    """The target along `waypoints` (a closed loop) from 8 s, the vehicle from `start`."""
    def change(d: dict[str, Any]) -> None:
        d["targets"][0]["motion"].update(waypoints=waypoints, speed_mps=speed, accel_mps2=2.0,
                                         start_s=8.0, speed_profile=profile,
                                         interpolation=interpolation, closed=True)
        d["vehicle"]["start"] = start
    return change


def figure_eight(half_length: float, n: int = 24) -> list[list[float]]:
    """A figure eight `2 half_length` long and `half_length` wide, through the origin."""
    pts = []
    for k in range(n):
        a = 2 * math.pi * k / n
        pts.append([round(half_length * math.sin(a), 3),
                    round(half_length * math.sin(a) * math.cos(a), 3)])
    return pts


def slalom() -> list[list[float]]:
    """y = sin(pi x / 4) from x = -8 to 8 (1.6 m radius at the crests), back along
    y = -4 with 2 m corners."""
    pts = [[round(0.8 * i, 3), round(math.sin(0.8 * i * math.pi / 4.0), 3)]
           for i in range(-10, 11)]
    return pts + [[9.5, -1.5], [8.0, -4.0], [-8.0, -4.0], [-9.5, -1.5]]


def _thrown_brick(d: dict[str, Any]) -> None:
    """Pushes of 1.5-2.5 m in 0.6-0.9 s (peaks of 3-8 m/s), 1-2 s apart."""
    d["targets"][0]["motion"].update(distance_m=[1.5, 2.5], push_s=[0.6, 0.9],
                                     pause_s=[1.0, 2.0], first_s=7.0)


def _drone_below(d: dict[str, Any]) -> None:
    """A 3 m/s drone 1 m up, 5 m below the follower, already under way as following
    starts."""
    d["targets"][0]["motion"].update(
        waypoints=[[0.0, -3.0], [4.5, -2.0], [4.0, 2.5], [0.0, 4.0], [-4.5, 2.0], [-4.0, -2.5]],
        speed_mps=3.0, height_m=1.0, accel_mps2=2.5)
    d["vehicle"]["altitude_m"] = 6.0
    d["servo"]["target_height_m"] = 1.0


def _drone_up_down(d: dict[str, Any]) -> None:
    """The shipped drone's loop, climbing and sinking between 1 and 2.5 m."""
    d["targets"][0]["motion"].update(waypoints=[
        [0.0, -3.0, 1.0], [3.0, -3.0, 2.5], [4.0, 0.0, 1.0], [3.0, 3.0, 2.5], [0.0, 3.5, 1.0],
        [-3.0, 3.0, 2.5], [-4.0, 0.0, 1.0], [-3.0, -3.0, 2.5]], height_m=None)


def _twin_moves(where: str) -> Callable[[dict[str, Any]], None]:
    def change(d: dict[str, Any]) -> None:
        car, twin = d["targets"][0]["motion"], d["targets"][1]["motion"]
        if where == "convoy":  # 3 m behind the car all the way, through the tunnel
            w = car["waypoints"]
            twin.clear()
            twin.update(type="path", waypoints=w[-1:] + w[:-1], closed=True,
                        speed_mps=car["speed_mps"], start_s=car["start_s"],
                        accel_mps2=car["accel_mps2"], interpolation="spline")
        elif where == "head_on":  # along the north straight the other way, 0.7 m aside
            twin.update(waypoints=[[-8.0, 2.5], [6.0, 2.5]], start_s=9.0, speed_mps=1.2)
        elif where == "parallel":  # alongside 1 m off, then away
            twin.update(waypoints=[[2.5, 2.8], [-4.0, 2.8], [-6.0, 5.0]], start_s=8.0)
    return change


def _stop_in_tunnel(d: dict[str, Any]) -> None:
    """The car stops 3 s inside the tunnel (27.3-30.5 s), then drives on."""
    d["targets"] = d["targets"][:1]
    d["targets"][0]["motion"]["speed_profile"] = [
        [8.0, 0.0], [9.0, 1.0], [27.0, 1.0], [27.3, 0.0], [30.5, 0.0], [31.5, 1.0]]


def _tree(d: dict[str, Any]) -> None:
    """No tunnel and no twin: a tree's canopy over the west corner."""
    d["targets"] = d["targets"][:1]
    d["tunnels"] = []
    _tree_at((-4.5, 1.8), 1.0, 3.0)(d)  # a tree's defaults
    _no_tunnel_query(d)


def _lens(fovy: float, altitude: float, speed: float, radius: float,
          half: tuple[float, float] = (4.5, 2.2)) -> Callable[[dict[str, Any]], None]:
    """A car loop seen through another lens or from another altitude."""
    def change(d: dict[str, Any]) -> None:
        _path(rounded_rectangle(*half, radius), speed, [0.0, half[1] - 1.5])(d)
        d["camera"]["fovy_deg"] = fovy
        d["vehicle"]["altitude_m"] = altitude
    return change


def _decoys(d: dict[str, Any]) -> None:
    """A blue car among a red car and a blue box of its size."""
    _path(rounded_rectangle(4.5, 2.2, 1.5), 1.5, [0.0, 0.7])(d)
    d["targets"][0]["color"] = [0.1, 0.3, 0.9]
    d["distractors"] = [
        {"name": "redcar", "shape": "rc_car", "position": [-2.0, 2.6]},
        {"name": "bluebox", "shape": "box", "position": [2.0, -1.0], "size": [0.4, 0.25, 0.2],
         "color": [0.1, 0.3, 0.9]}]


def _light(**light: float) -> Callable[[dict[str, Any]], None]:
    """`[world.light]` set to `light` (the sun's intensity and elevation, the ambient
    light, clouds)."""
    def change(d: dict[str, Any]) -> None:
        d["world"]["light"] = dict(light)
    return change


def _ground(kind: str, lines: bool = False) -> Callable[[dict[str, Any]], None]:
    """The ground a texture made by code (`grass`, `asphalt`, `gravel`), lane lines on it."""
    def change(d: dict[str, Any]) -> None:
        d["world"]["ground"] = {"type": kind, "lines": lines}
    return change


def _both(*changes: Callable[[dict[str, Any]], None]) -> Callable[[dict[str, Any]], None]:
    """`changes`, one after the other."""
    def change(d: dict[str, Any]) -> None:
        for c in changes:
            c(d)
    return change


def _canopies(d: dict[str, Any]) -> None:
    """No tunnel and no twin: trees over the west and the east corners, the car at 2 m/s
    (it turns under each canopy and comes out heading elsewhere)."""
    _tree(d)
    d["occluders"].append({"type": "tree", "name": "tree2", "position": [4.5, -1.8]})
    d["targets"][0]["motion"].update(speed_mps=2.0, accel_mps2=2.0)


def _long_straight_tunnel(d: dict[str, Any]) -> None:
    """A 12 m tunnel on the south straight of an 18 x 5 m loop: a 1.2 m/s car hidden 10 s."""
    d["targets"][0]["motion"].update(waypoints=rounded_rectangle(9.0, 2.5, 1.5), speed_mps=1.2,
                                     accel_mps2=1.0, start_s=8.0)
    d["tunnels"] = [{"name": "tunnel", "position": [0.0, -2.5], "yaw_deg": 0.0,
                     "length_m": 12.0, "inner_width_m": 0.6, "inner_height_m": 0.35}]
    d["vehicle"]["start"] = [0.0, 1.0]
    _no_tunnel_query(d)



def _rotated(change: Callable[[dict[str, Any]], None],
             degrees: float) -> Callable[[dict[str, Any]], None]:
    """`change`, then the whole layout turned by `degrees` about the origin (the target's
    path, tunnels, occluders, the vehicle's start; the camera keeps its heading)."""
    a = math.radians(degrees)

    def turn(p: list[float]) -> list[float]:
        c, s = math.cos(a), math.sin(a)
        return [c * p[0] - s * p[1], s * p[0] + c * p[1], *p[2:]]

    def change_turned(d: dict[str, Any]) -> None:
        change(d)
        for t in d["targets"]:
            m = t["motion"]
            if "waypoints" in m:
                m["waypoints"] = [turn(w) for w in m["waypoints"]]
        for o in [*d.get("tunnels", []), *d.get("occluders", [])]:
            o["position"] = turn(o["position"])
            o["yaw_deg"] = o.get("yaw_deg", 0.0) + degrees
        d["vehicle"]["start"] = turn(d["vehicle"]["start"])
    return change_turned

def _slows_inside(d: dict[str, Any]) -> None:
    """`_tunnel_then_turn(8.0)` at 2 m/s, slowing to 0.8 m/s a metre into the tunnel: it
    comes out 4.4 s after its straight-on prediction."""
    _tunnel_then_turn(8.0)(d)
    d["targets"][0]["motion"]["speed_profile"] = [
        [8.0, 0.0], [10.0, 2.0], [15.5, 2.0], [16.5, 0.8], [40.0, 0.8]]


def _twins_by_the_exit(d: dict[str, Any]) -> None:
    """`_tunnel_then_turn(6.0)` without the moving twin: twins parked 0.75 m either side
    of the car's path just past the exit."""
    _tunnel_then_turn(6.0)(d)
    d["targets"] = d["targets"][:1]
    d["distractors"] = [
        {"name": "twinA", "shape": "rc_car", "position": [4.8, -3.25], "yaw_deg": 0.0,
         "size": [0.3, 0.3, 0.3]},
        {"name": "twinB", "shape": "rc_car", "position": [3.2, -1.75], "yaw_deg": 0.0,
         "size": [0.3, 0.3, 0.3]}]


def _drone_at(speed: float, height: float, altitude: float,
              shipped_loop: bool = False) -> Callable[[dict[str, Any]], None]:
    """The held-out drone's loop (or the shipped one's, `shipped_loop`) at `speed`,
    `height` up, the follower at `altitude` (clamped at 4.5 m/s): under way as following
    starts."""
    def change(d: dict[str, Any]) -> None:
        loop = d["targets"][0]["motion"]["waypoints"]
        _drone(d)
        d["targets"][0]["motion"].update(speed_mps=speed, height_m=height, accel_mps2=2.5)
        if shipped_loop:
            d["targets"][0]["motion"]["waypoints"] = loop
        d["vehicle"]["altitude_m"] = altitude
        d["servo"]["target_height_m"] = height
        d["servo"]["max_speed_mps"] = 4.5
    return change


def _tree_at(position: tuple[float, float], radius: float,
             height: float = 3.2) -> Callable[[dict[str, Any]], None]:
    """A tree's canopy (`radius`, 1.2 m deep up to `height`) at `position`, the only
    occluder: over the 2 m/s drone's loop (1.5 m up) or a car's corner, hidden as it
    turns."""
    def change(d: dict[str, Any]) -> None:
        d["occluders"] = [{"type": "tree", "name": "tree", "position": list(position),
                           "height_m": height, "canopy_radius_m": radius,
                           "canopy_depth_m": 1.2}]
    return change


def _parked_drone(position: tuple[float, float]) -> Callable[[dict[str, Any]], None]:
    """A look-alike drone parked on the ground at `position`."""
    def change(d: dict[str, Any]) -> None:
        d["distractors"] = [{"name": "twin", "shape": "drone", "position": list(position)}]
    return change


def _turns_back_inside(d: dict[str, Any]) -> None:
    """The car drives 2 m into a 3 m tunnel, turns back and comes out where it went in."""
    d["targets"][0]["motion"].update(
        waypoints=[[-4.0, 2.0], [-4.0, -1.0], [-3.0, -1.8], [1.0, -1.8], [2.0, -1.8],
                   [1.0, -1.8], [-3.0, -1.8], [-5.0, -1.0], [-5.0, 3.0]],
        closed=False, interpolation="linear", speed_mps=1.0, accel_mps2=1.0, start_s=8.0)
    d["tunnels"] = [{"name": "tunnel", "position": [1.5, -1.8], "yaw_deg": 0.0,
                     "length_m": 3.0}]
    d["vehicle"]["start"] = [-3.0, 1.0]
    _no_tunnel_query(d)


def _stop_profile(start: float, speed: float, stop: float, hold: float, brake_s: float,
                  go_s: float) -> list[list[float]]:
    """Up to `speed` 1 s after `start`, braking at `stop` to rest within `brake_s`, at
    rest for `hold`, back to `speed` within `go_s`."""
    return [[start, 0.0], [start + 1.0, speed], [stop, speed], [stop + brake_s, 0.0],
            [stop + brake_s + hold, 0.0], [stop + brake_s + hold + go_s, speed]]


def _stops_under_tree(stop: float, hold: float) -> Callable[[dict[str, Any]], None]:
    """`tree_over_path`'s car (hidden 13.5-15.6 s) brakes at `stop` under the canopy and
    waits `hold` seconds there."""
    def change(d: dict[str, Any]) -> None:
        _tree(d)
        d["targets"][0]["motion"]["speed_profile"] = _stop_profile(8.0, 1.0, stop, hold,
                                                                   0.3, 0.8)
    return change


def _drone_stops_under_tree(stop: float) -> Callable[[dict[str, Any]], None]:
    """`drone_under_tree`'s drone (hidden 9.3-10.5 s) brakes at `stop` and hovers 2 s."""
    def change(d: dict[str, Any]) -> None:
        _tree_at((4.0, 0.0), 1.2)(d)
        d["targets"][0]["motion"]["speed_profile"] = _stop_profile(6.0, 2.0, stop, 2.0,
                                                                   0.5, 1.0)
    return change


HARD_BRAKES = [[8.0, 0.0], [9.0, 3.0], [12.0, 3.0], [12.5, 0.0], [14.0, 0.0], [15.0, 3.0],
               [18.0, 3.0], [18.4, 0.0], [19.0, 0.0], [20.0, 2.5], [30.0, 2.5]]


def family() -> dict[str, tuple[Scenario, float]]:
    """name: (scenario, seconds of following of its full run)."""
    f: dict[str, tuple[Scenario, float]] = {}

    def add(name: str, base: str, change: Callable[[dict[str, Any]], None],
            duration: float, expect: dict[str, Any] = BOUNDS) -> None:
        f[name] = (_build(base, change, name, expect), duration)

    add("car_1p5mps_r2", "fast_car", _car_loop(1.5, 2.0), 30.0)
    add("car_2mps_r1p2", "fast_car", _car_loop(2.0, 1.2), 30.0)
    add("car_2p5mps_r1p5", "fast_car", _car_loop(2.5, 1.5), 30.0)
    add("car_3mps_r3", "fast_car", _car_loop(3.0, 3.0, half_x=6.0, half_y=3.5), 30.0)
    add("stop_go_other", "stop_go", _stop_go, 30.0)
    add("tunnel_3m_turn", "long_tunnel", _tunnel_then_turn(3.0), 30.0, TUNNEL_BOUNDS)
    add("tunnel_6m_turn", "long_tunnel", _tunnel_then_turn(6.0), 30.0, TUNNEL_BOUNDS)
    add("tunnel_8m_turn", "long_tunnel", _tunnel_then_turn(8.0), 30.0, TUNNEL_BOUNDS)
    add("bridge_7m_turn", "long_tunnel", _bridge_then_turn(7.0), 30.0, TUNNEL_BOUNDS)
    add("twin_crossing_straight", "twin_crossing", _twin("crossing_straight"), 20.0,
        {**BOUNDS, "tracking_error_mean_m": "<= 0.3"})
    add("twin_crossing_corner", "twin_crossing", _twin("crossing_corner"), 20.0,
        {**BOUNDS, "tracking_error_mean_m": "<= 0.3"})
    add("twin_parked_corner", "twin_parked", _twin("parked_corner"), 30.0, TUNNEL_BOUNDS)
    add("twin_parked_entrance", "twin_parked", _twin("parked_entrance"), 30.0,
        TUNNEL_BOUNDS)
    add("cam_1280x720", "rc_car", _camera(1280, 720), 30.0, TUNNEL_BOUNDS)
    add("alt_3m_2mps", "fast_car", _altitude(3.0), 30.0)
    add("alt_7m_2mps", "fast_car", _altitude(7.0), 30.0)
    add("drone_2p5mps", "fast_drone", _drone, 30.0)
    # The second batch (written after the first was met; the rest gate was built on
    # brick_thrown, so that one is no longer held out).
    add("brick_thrown", "brick", _thrown_brick, 30.0)
    add("fig8_2mps", "fast_car", _path(figure_eight(5.0), 2.0, [0.0, -1.0]), 30.0)
    add("slalom_2p5mps", "fast_car", _path(slalom(), 2.5, [-8.0, -1.5]), 30.0)
    add("square_linear_1p5mps", "fast_car",
        _path([[-3, -3], [3, -3], [3, 3], [-3, 3]], 1.5, [-3.0, -1.5], "linear"), 30.0)
    add("hard_brake_3mps", "fast_car",
        _path(rounded_rectangle(6.0, 3.0, 2.0), 0.0, [0.0, 1.5], profile=HARD_BRAKES), 30.0)
    add("oval_3mps_r2p5_alt5", "fast_car", _lens(60.0, 5.0, 3.0, 2.5, (6.0, 3.0)), 30.0)
    add("wide_fov_2p5mps_alt3", "fast_car", _lens(90.0, 3.0, 2.5, 1.2), 30.0)
    add("narrow_fov_2mps_alt5", "fast_car", _lens(40.0, 5.0, 2.0, 1.5), 30.0)
    add("drone_3mps_below", "fast_drone", _drone_below, 30.0)
    add("drone_up_down", "fast_drone", _drone_up_down, 30.0)
    add("twin_convoy", "twin_crossing", _twin_moves("convoy"), 30.0, TUNNEL_BOUNDS)
    add("twin_head_on", "twin_crossing", _twin_moves("head_on"), 25.0)
    add("twin_parallel", "twin_crossing", _twin_moves("parallel"), 25.0)
    add("stop_in_tunnel", "twin_crossing", _stop_in_tunnel, 32.0, TUNNEL_BOUNDS)
    add("tree_over_path", "twin_crossing", _tree, 30.0, TUNNEL_BOUNDS)
    add("blue_car_decoys", "fast_car", _decoys, 30.0)
    # At dusk: a low, weak sun and little sky light, the car's sides in shadow.
    add("distractors_dusk", "distractors",
        _light(intensity=0.35, ambient=0.12, elevation_deg=25.0), 30.0, TUNNEL_BOUNDS)
    # A fourth, from probing new classes once the third was met (a 3.5 m/s car on 4 m
    # corners, a 12 m tunnel, a 6 m tunnel at 2.5 m/s, twins crossing at 2 m/s or
    # overtaking, a twin driving away from the exit, stop-and-go through the tunnel,
    # a speed-up to 3.5 m/s all passed; the first two are kept): canopies over corners
    # taken at 2 m/s, and the drone at 3 m/s.
    add("car_3p5mps_r4", "fast_car", _car_loop(3.5, 4.0, half_x=7.0, half_y=5.0), 30.0)
    add("tunnel_12m_straight", "long_tunnel", _long_straight_tunnel, 40.0, TUNNEL_BOUNDS)
    add("canopies_2mps", "twin_crossing", _canopies, 30.0, TUNNEL_BOUNDS)
    add("drone_3mps", "fast_drone", _drone_at(3.0, 2.0, 5.0), 30.0)
    # A fifth: the tunnels at other headings than the world's axes.
    add("tunnel_12m_yaw45", "long_tunnel", _rotated(_long_straight_tunnel, 45.0), 40.0,
        TUNNEL_BOUNDS)
    # A sixth, probing new classes: a car slowing inside the tunnel, twins parked either
    # side of the exit (a 12 m tunnel at 0.6 m/s, hidden 20 s, a twin driving ahead
    # through the tunnel, a 3 m/s car through a 640x480 camera, 9 m altitude met the
    # targets at once).
    add("tunnel_8m_slowdown", "long_tunnel", _slows_inside, 32.0, TUNNEL_BOUNDS)
    add("twins_flank_exit", "long_tunnel", _twins_by_the_exit, 30.0, TUNNEL_BOUNDS)
    # A seventh, the fast drone at other speeds, depths and loops (at 2.8 m/s starting
    # 0.4 s later, 2.5 m/s on the shipped loop 3 m below and 3 m/s starting after
    # following does met the targets; 3 m/s 4 m below on the held-out loop and 3.5 m/s 5 m
    # below did not, as the two kept here).
    add("drone_3p2mps_depth4", "fast_drone", _drone_at(3.2, 2.0, 6.0), 30.0)
    add("drone_3mps_loop_depth3", "fast_drone", _drone_at(3.0, 1.5, 4.5, shipped_loop=True),
        30.0)
    # An eighth, other light and ground (grass under the shipped loop and a low sun's long
    # shadows over the parked twin met the targets at once): the twin crossing at dusk,
    # the shipped loop by night, clouds over the look-alikes, the twin on asphalt, a 2 m/s
    # loop on gravel with lane lines.
    add("dusk_twin_crossing", "twin_crossing",
        _light(intensity=0.3, ambient=0.1, elevation_deg=20.0), 30.0, TUNNEL_BOUNDS)
    add("night_rc_car", "rc_car", _light(intensity=0.15, ambient=0.06, elevation_deg=15.0),
        30.0, TUNNEL_BOUNDS)
    add("clouds_distractors", "distractors", _light(cloud_depth=0.8, cloud_period_s=8.0),
        30.0, TUNNEL_BOUNDS)
    add("asphalt_twin_crossing", "twin_crossing", _ground("asphalt"), 30.0, TUNNEL_BOUNDS)
    add("gravel_lines_car2", "fast_car", _both(_car_loop(2.0, 2.0), _ground("gravel", True)),
        30.0)
    # A ninth, probing new classes (two tunnels at a corner, two 2.5 m tunnels 2 m apart,
    # three tunnels, a twin drone crossing, a parked look-alike drone, the parked twin
    # through a 640x480 camera, stop-and-go by a parked twin and through a tunnel, a
    # 3 m/s car through a tunnel and out into a turn, a twin crossing the exit as the
    # car comes out, a twin alongside 0.6 m off, a 3 m/s car from 7 m through 640x480
    # met the targets at once): a drone turning under a tree (three places; one with a
    # look-alike drone parked past it), a car turning under a tree, a car turning back
    # inside a tunnel.
    add("drone_under_tree", "fast_drone", _tree_at((4.0, 0.0), 1.2), 30.0)
    add("drone_under_corner_tree", "fast_drone", _tree_at((3.3, 2.6), 1.3), 30.0)
    add("drone_under_wide_tree", "fast_drone", _tree_at((4.0, 0.0), 1.8, 3.4), 30.0)
    add("drone_under_tree_twin", "fast_drone",
        _both(_tree_at((4.0, 0.0), 1.2), _parked_drone((5.2, 1.6))), 30.0)
    add("car_under_corner_tree", "fast_car",
        _both(_car_loop(2.0, 2.0), _tree_at((-3.9, -1.6), 1.1, 3.0)), 30.0)
    add("tunnel_turn_back", "long_tunnel", _turns_back_inside, 25.0, TUNNEL_BOUNDS)
    # Tenth batch: targets that stop while hidden under a tree, seen again at rest.
    add("car_stops_under_tree", "twin_crossing", _stops_under_tree(14.3, 3.0), 30.0,
        TUNNEL_BOUNDS)
    add("car_stops_under_tree_long", "twin_crossing", _stops_under_tree(14.3, 6.0), 30.0,
        TUNNEL_BOUNDS)
    add("drone_stops_under_tree", "fast_drone", _drone_stops_under_tree(9.6), 30.0)
    add("drone_stops_at_tree_edge", "fast_drone", _drone_stops_under_tree(10.0), 30.0)
    return f


def fly(scenario: Scenario, duration: float, out: Path) -> dict[str, Any]:
    result = run_scenario(scenario, out, RunOptions(duration_s=duration, progress=False,
                                                    record=False))
    return result.summary


def row(name: str, s: dict[str, Any]) -> str:
    reacq = [o["reacquired_after_s"] for o in s.get("occlusions", []) if o["end_s"]]
    worst = "-" if not reacq else ("never" if None in reacq else f"{max(reacq):.2f}")
    failed = [e["metric"] for e in s.get("expectations", []) if not e["passed"]]
    return (f"| `{name}` | {s['tracking_error_mean_m']:.3f} | "
            f"{s['target_in_view_fraction']:.3f} | {s.get('lost_time_s', 0.0):.1f} | "
            f"{s.get('false_lock_frames', 0)} | {worst} | "
            f"{'pass' if not failed else 'fail: ' + ', '.join(failed)} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*")
    parser.add_argument("--duration", type=float, default=None)
    args = parser.parse_args()
    fam = family()
    print("| scenario | tracking error mean (m) | in view | lost (s) | false-lock frames | "
          "worst reacquisition (s) | bounds |")
    print("|---|---|---|---|---|---|---|")
    with TemporaryDirectory() as tmp:
        for name in args.names or fam:
            sc, duration = fam[name]
            t0 = time.perf_counter()
            s = fly(sc, args.duration or duration, Path(tmp) / name)
            print(row(name, s) + f" <!-- {time.perf_counter() - t0:.0f} s -->", flush=True)


if __name__ == "__main__":
    main()
