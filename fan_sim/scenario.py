"""Scenario files: the world, its targets and their motion, the vehicle, the follower.

A scenario is a TOML file (see docs/scenarios.md for every field). `load_scenario`
reads it into the pydantic models below; any problem (missing file, bad TOML, a
missing or mistyped field, a reference to an object that does not exist) raises one
`ScenarioError` whose message names the file, the field and what is allowed, ready to
print to a user without a traceback.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    ValidationError,
    model_validator,
)

from fan_core.config import (
    FollowerConfig,
    PerceptionConfig,
    ServoConfig,
    StrictModel,
    TrackingConfig,
)
from fan_core.control.mount import Gimbal
from fan_sim.expect import DEFAULT_EXPECT, Expectation, parse_expect
from fan_sim.paths import scenarios_dir
from fan_sim.realism.config import RealismSection, under_profile
from fan_sim.realism.ground import GroundSection, LightSection
from fan_sim.realism.wind import WindSection

DEFAULT_SCENARIO = "rc_car"

# Names that queries may use with `on` besides the scenario's own objects.
RESERVED_NAMES = ("ground", "vehicle")

# Bounds of every position, height and time in a scenario (docs/scenarios.md). Values
# beyond them are typos, and some would overflow or stall the run (a 1e12 m start).
MAX_COORD_M = 1000.0  # |x|, |y|: a 2 km square around the origin (the ground: <= 500 m)
MAX_HEIGHT_M = 100.0  # z of points; the follower flies at most this high
MAX_TIME_S = 3600.0  # the longest run
MAX_PATH_M = 10_000.0  # length of a path through its waypoints (resampled every 5 mm)
# Longest climb to the altitude (and descent from it) at the vehicle's speeds: the runner
# gives take-off and landing 30 s each, and the last metres go slower.
CLIMB_LIMIT_S = 20.0
# The vehicle's frame and feet from its centre (scenes/quadrotor.xml: what collides; the
# props, 0.42 m, are drawn only), and the free air it needs above its altitude.
VEHICLE_REACH_M = 0.2
VEHICLE_HEADROOM_M = 0.3
# Ground footprint (a radius) of a distractor that is a parked copy of a target model.
MODEL_REACH_M = {"rc_car": 0.2, "drone": 0.3, "brick": 0.15}

Name = Annotated[str, Field(pattern=r"^[A-Za-z][A-Za-z0-9_-]*$", max_length=40)]
Coord = Annotated[StrictFloat, Field(ge=-MAX_COORD_M, le=MAX_COORD_M)]
Height = Annotated[StrictFloat, Field(ge=0.0, le=MAX_HEIGHT_M)]
Seconds = Annotated[StrictFloat, Field(ge=0.0, le=MAX_TIME_S)]
Degrees = Annotated[StrictFloat, Field(ge=-360.0, le=360.0)]
Vec2 = tuple[Coord, Coord]


def _check_point(value: tuple[float, ...]) -> tuple[float, ...]:
    if len(value) not in (2, 3):
        raise ValueError(f"a point is [x, y] or [x, y, z] in metres, got {len(value)} value(s)")
    if len(value) == 3 and not 0.0 <= value[2] <= MAX_HEIGHT_M:
        raise ValueError(f"the z of a point is 0..{MAX_HEIGHT_M:g} m above the ground, "
                         f"got {value[2]}")
    return value


# [x, y] or [x, y, z]; the schema's item counts document what the validator enforces.
Point = Annotated[tuple[Coord, ...], Field(json_schema_extra={"minItems": 2, "maxItems": 3}),
                  AfterValidator(_check_point)]
Unit = Annotated[StrictFloat, Field(ge=0.0, le=1.0)]
Rgb = tuple[Unit, Unit, Unit]
Speed = Annotated[StrictFloat, Field(ge=0.0, le=30.0)]
PushSeconds = Annotated[StrictFloat, Field(ge=0.05, le=60.0)]
PushMetres = Annotated[StrictFloat, Field(ge=0.0, le=100.0)]
Size = Annotated[StrictFloat, Field(gt=0.0, le=20.0)]


class ScenarioError(ValueError):
    """A scenario could not be found or is invalid; str() is a message for the user."""


_Strict = StrictModel  # the former name, for code written against it


def _check_range(value: tuple[float, float], what: str) -> None:
    if value[0] > value[1]:
        raise ValueError(f"{what} is a [min, max] range, got min {value[0]} > max {value[1]}")


class ScenarioSection(StrictModel):
    name: Name = Field(description="the run's name (summary, recording, default `--out`)")
    seed: StrictInt = Field(
        0, ge=0, le=2**32 - 1,
        description="every random draw in the run comes from it (brick pushes, ...)")
    duration_s: StrictFloat = Field(
        gt=0.0, le=MAX_TIME_S, description="how long `fan run` follows (simulated seconds)")
    description: str = Field("", description="one line for humans")
    target: Name | None = Field(
        None, description="the target the follower follows (default: the first); metrics "
        "compare against it. Must name a `[[targets]]` entry")


class WorldSection(StrictModel):
    physics_rate_hz: StrictFloat = Field(
        250.0, ge=250.0, le=5000.0, description="MuJoCo step rate (timestep = 1 / rate)")
    control_rate_hz: StrictFloat = Field(
        250.0, ge=50.0, le=5000.0, description="rate of the in-process vehicle's controller; "
        "must divide `physics_rate_hz` a whole number of times (e.g. 250 with 500)")
    ground_size_m: StrictFloat = Field(
        40.0, gt=2.0, le=500.0, description="side of the square, textured ground (1 m "
        "checker tiles)")
    shadows: StrictBool = Field(
        False, description="shadow mapping; costs render time with the software renderer")
    wind: WindSection = Field(
        WindSection(), description="`[world.wind]`: steady wind and Dryden gusts")
    ground: GroundSection = Field(
        GroundSection(), description="`[world.ground]`: checker, or a texture made by code")
    light: LightSection | None = Field(
        None, description="`[world.light]`: the sun and clouds; none = the fixed light")

    @model_validator(mode="after")
    def _control_divides_physics(self) -> WorldSection:
        ratio = self.physics_rate_hz / self.control_rate_hz
        if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"control_rate_hz ({self.control_rate_hz}) must divide physics_rate_hz "
                f"({self.physics_rate_hz}) a whole number of times (e.g. 250 with 500)"
            )
        return self

    @property
    def physics_dt(self) -> float:
        return 1.0 / self.physics_rate_hz

    @property
    def control_decimation(self) -> int:
        return round(self.physics_rate_hz / self.control_rate_hz)


class MountSection(StrictModel):
    """How the camera hangs under the vehicle: `rigid` (today) or a stabilised 2-axis
    `gimbal` (fan_core.control.mount)."""

    type: Literal["rigid", "gimbal"] = Field("rigid", description="rigid or gimbal")
    roll_limit_deg: StrictFloat = Field(
        30.0, ge=0.0, le=90.0, description="gimbal roll travel, +-")
    pitch_limit_deg: StrictFloat = Field(
        30.0, ge=0.0, le=90.0, description="gimbal pitch travel, +-")
    time_constant_s: StrictFloat = Field(
        0.05, ge=0.0, le=2.0, description="gimbal lag; 0 = none")

    def gimbal(self) -> Gimbal | None:
        if self.type == "rigid":
            return None
        return Gimbal(math.radians(self.roll_limit_deg), math.radians(self.pitch_limit_deg),
                      self.time_constant_s)


class CameraSection(StrictModel):
    width: StrictInt = Field(320, ge=16, le=1920, description="image width in pixels")
    height: StrictInt = Field(240, ge=16, le=1440, description="image height in pixels")
    fovy_deg: StrictFloat = Field(
        60.0, gt=5.0, lt=150.0, description="vertical field of view; pixels are square, "
        "principal point at the centre")
    rate_hz: StrictFloat = Field(
        30.0, ge=1.0, le=250.0, description="frames per simulated second "
        "(`World.advance_frame`)")
    mount: MountSection = Field(MountSection(), description="`[camera.mount]`")


class VehicleSection(StrictModel):
    start: Vec2 = Field((0.0, 0.0), description="where it stands, disarmed, at t = 0: not "
                        f"under nor within {VEHICLE_REACH_M:g} m of a tunnel, occluder or "
                        "distractor lower than its altitude (it climbs straight up)")
    altitude_m: StrictFloat = Field(
        4.0, ge=0.5, le=100.0, description="take-off altitude above the start (the follower "
        "flies there); climbing to it at `takeoff_speed_mps`, and down at `land_speed_mps`, "
        f"takes at most {CLIMB_LIMIT_S:g} s")
    yaw_deg: Degrees = Field(0.0, description="heading at the start (0 = east, 90 = north)")
    motor_time_constant_s: StrictFloat = Field(
        0.02, ge=0.0, le=0.5, description="first-order lag of each motor's thrust behind its "
        "command; 0 = none")
    command_timeout_s: StrictFloat = Field(
        0.5, gt=0.0, le=10.0,
        description="a velocity command older than this is replaced by a hover")
    max_speed_mps: StrictFloat = Field(
        5.0, gt=0.0, le=20.0, description="velocity commands are clamped to this speed")
    max_tilt_deg: StrictFloat = Field(
        35.0, gt=5.0, le=60.0, description="the controller never tilts further")
    takeoff_speed_mps: StrictFloat = Field(1.5, gt=0.0, le=5.0, description="climb speed")
    land_speed_mps: StrictFloat = Field(
        0.7, gt=0.0, le=3.0, description="descent speed (slower over the last half metre)")

    @model_validator(mode="after")
    def _climb_and_descent_fit_the_timeouts(self) -> VehicleSection:
        for what, speed, height in (("takeoff", self.takeoff_speed_mps, self.altitude_m),
                                    ("land", self.land_speed_mps, self.altitude_m - 0.5)):
            if height / speed > CLIMB_LIMIT_S:
                raise ValueError(
                    f"{what}_speed_mps {speed} m/s covers altitude_m {self.altitude_m} m in "
                    f"{height / speed:.0f} s; at most {CLIMB_LIMIT_S:g} s (the run's take-off "
                    f"and landing time out at 30 s): raise the speed or lower the altitude")
        return self


class StillMotion(StrictModel):
    type: Literal["still"] = Field(description="stands still")
    position: Point = Field(description="`[x, y]` on the ground; a drone needs `[x, y, z]`")
    yaw_deg: Degrees = Field(0.0, description="heading")


class PathMotion(StrictModel):
    """Along waypoints (a closed loop by default) with a speed profile.

    The speed is `speed_mps`, reached at `accel_mps2` after waiting until `start_s`,
    unless `speed_profile` gives (time_s, speed_mps) points, linear in between and held
    after the last one (zero before the first).
    """

    type: Literal["path"] = Field(description="along waypoints")
    waypoints: list[Point] = Field(
        min_length=2, max_length=1000, description="the route, passing through every point "
        f"(>= 3 when closed; at most {MAX_PATH_M:g} m through them)")
    closed: StrictBool = Field(
        True, description="loop back to the first point; an open path stops at its last point")
    interpolation: Literal["spline", "linear"] = Field(
        "spline", description="centripetal Catmull-Rom through the points, or straight segments")
    height_m: Height | None = Field(
        None, description="z of `[x, y]` waypoints (default: on the ground); a drone needs it "
        "(or 3-D waypoints)")
    speed_mps: StrictFloat = Field(1.0, ge=0.0, le=30.0, description="cruise speed along the path")
    start_s: Seconds = Field(0.0, description="stands still until then")
    accel_mps2: StrictFloat = Field(
        1.0, gt=0.0, le=50.0, description="ramps from 0 to `speed_mps` at this rate")
    speed_profile: list[tuple[Seconds, Speed]] | None = Field(
        None, max_length=1000, description="`[time_s, speed_mps]` points replacing the three "
        "above: speed linear between them, zero before the first, held after the last; times "
        "increasing")

    @model_validator(mode="after")
    def _check(self) -> PathMotion:
        if self.closed and len(self.waypoints) < 3:
            raise ValueError("a closed path needs at least 3 waypoints")
        for a, b in zip(self.waypoints, self.waypoints[1:], strict=False):
            if math.dist(a[:2], b[:2]) < 1e-6 and (len(a) < 3 or len(b) < 3 or a[2] == b[2]):
                raise ValueError(
                    f"consecutive waypoints {list(a)} and {list(b)} are the same point")
        z = self.height_m or 0.0
        pts = [(w[0], w[1], w[2] if len(w) == 3 else z) for w in self.waypoints]
        legs = zip(pts, pts[1:] + pts[:1] if self.closed else pts[1:], strict=False)
        length = sum(math.dist(p, q) for p, q in legs)
        if length > MAX_PATH_M:
            raise ValueError(f"the path through the waypoints is {length:.0f} m long; at most "
                             f"{MAX_PATH_M:g} m")
        if self.speed_profile is not None:
            times = [p[0] for p in self.speed_profile]
            if not self.speed_profile:
                raise ValueError("speed_profile needs at least one [time_s, speed_mps] point")
            if any(t1 <= t0 for t0, t1 in zip(times, times[1:], strict=False)):
                raise ValueError(f"speed_profile times must be increasing, got {times}")
        return self


class BurstsMotion(StrictModel):
    """Moved by hand: still, then pushed a random distance in a random direction over a
    short time, again and again, inside `area`. Random draws come from the scenario seed."""

    type: Literal["bursts"] = Field(description="moved by hand (ground targets)")
    start: Vec2 = Field(description="where it lies at t = 0; inside `area`")
    yaw_deg: Degrees = Field(0.0, description="heading at the start")
    area: tuple[Coord, Coord, Coord, Coord] = Field(
        description="`[x_min, y_min, x_max, y_max]`: it is never pushed out of this rectangle")
    first_s: Seconds = Field(3.0, description="time of the first push")
    pause_s: tuple[Seconds, Seconds] = Field(
        (2.0, 5.0), description="`[min, max]`: still this long between pushes (uniform draw)")
    # At least 50 ms a push: the pushes are drawn one by one as time passes.
    push_s: tuple[PushSeconds, PushSeconds] = Field(
        (0.5, 1.5), description="`[min, max]`: each push lasts this long, with a smooth start "
        "and stop")
    distance_m: tuple[PushMetres, PushMetres] = Field(
        (0.3, 1.2), description="`[min, max]`: how far each push moves it, in a random "
        "direction")
    turn_deg: StrictFloat = Field(45.0, ge=0.0, le=180.0, description="largest turn per push")

    @model_validator(mode="after")
    def _check(self) -> BurstsMotion:
        x0, y0, x1, y1 = self.area
        if not (x0 < x1 and y0 < y1):
            raise ValueError(f"area {list(self.area)} must be [x_min, y_min, x_max, y_max]")
        if not (x0 <= self.start[0] <= x1 and y0 <= self.start[1] <= y1):
            raise ValueError(f"start {list(self.start)} lies outside area {list(self.area)}")
        _check_range(self.pause_s, "pause_s")
        _check_range(self.push_s, "push_s")
        _check_range(self.distance_m, "distance_m")
        return self


Motion = Annotated[StillMotion | PathMotion | BurstsMotion, Field(discriminator="type")]
MOTION_TYPES = ("still", "path", "bursts")


class TargetSpec(StrictModel):
    name: Name = Field(description="unique among targets, tunnels and distractors; `ground` "
                       "and `vehicle` are reserved")
    kind: Literal["rc_car", "drone", "brick"] = Field(
        description="the model (`scenes/targets/<kind>.xml`): red RC car (0.44 m), "
        "blue-and-yellow small drone (0.36 m), orange clay brick (0.23 m)")
    motion: Motion = Field(description="how it moves; `type` picks one of the three below")
    color: Rgb | None = Field(
        None, description="replaces the model's main colour (car paint, drone frame, brick "
        "clay)")

    @model_validator(mode="after")
    def _drone_height(self) -> TargetSpec:
        m = self.motion
        if self.kind == "drone" and isinstance(m, PathMotion) and m.height_m is None:
            if any(len(w) == 2 for w in m.waypoints):
                raise ValueError("a drone's path needs height_m or 3-D waypoints [x, y, z]")
        if self.kind == "drone" and isinstance(m, StillMotion) and len(m.position) == 2:
            raise ValueError("a still drone needs a 3-D position [x, y, z] (its height)")
        if self.kind == "drone" and isinstance(m, BurstsMotion):
            raise ValueError("motion type 'bursts' is for ground objects; use 'path' for a drone")
        return self


class TunnelSpec(StrictModel):
    name: Name = Field("tunnel", description="unique; queries may click `on` it")
    position: Vec2 = Field(description="centre of the tunnel on the ground")
    yaw_deg: Degrees = Field(0.0, description="direction of its axis (ENU)")
    length_m: StrictFloat = Field(2.0, gt=0.1, le=50.0, description="along the axis")
    inner_width_m: StrictFloat = Field(
        0.6, gt=0.05, le=10.0, description="free space inside (the RC car is 0.22 m wide)")
    inner_height_m: StrictFloat = Field(
        0.35, gt=0.05, le=10.0, description="free space inside (the RC car is 0.16 m tall)")
    wall_m: StrictFloat = Field(0.06, gt=0.005, le=1.0, description="wall and roof thickness")
    color: Rgb = Field((0.50, 0.50, 0.56), description="`[r, g, b]`")

    @property
    def outer_width_m(self) -> float:
        """Across its walls: its footprint's width."""
        return self.inner_width_m + 2 * self.wall_m


class _OccluderBase(StrictModel):
    name: Name = Field(description="unique; queries may click `on` it")
    position: Vec2 = Field(description="centre on the ground, x y")
    yaw_deg: Degrees = Field(0.0, description="heading of its length axis, ENU")
    color: Rgb | None = Field(None, description="default: its type's colour")


class TreeOccluder(_OccluderBase):
    """A trunk under an ellipsoid canopy."""

    type: Literal["tree"] = Field(description="a tree")
    height_m: StrictFloat = Field(3.0, gt=0.2, le=30.0, description="top of the canopy")
    canopy_radius_m: StrictFloat = Field(1.0, gt=0.05, le=15.0, description="horizontal")
    canopy_depth_m: StrictFloat = Field(1.2, gt=0.05, le=20.0, description="vertical extent")
    trunk_radius_m: StrictFloat = Field(0.1, gt=0.01, le=2.0, description="trunk radius")

    @model_validator(mode="after")
    def _check(self) -> TreeOccluder:
        if self.canopy_depth_m >= self.height_m:
            raise ValueError(f"canopy_depth_m ({self.canopy_depth_m}) must be less than "
                             f"height_m ({self.height_m}): the trunk holds it up")
        return self


class BridgeOccluder(_OccluderBase):
    """A deck on two piers; ground targets pass under it along its width axis."""

    type: Literal["bridge"] = Field(description="a bridge")
    length_m: StrictFloat = Field(3.0, gt=0.2, le=50.0, description="span, along yaw")
    width_m: StrictFloat = Field(1.5, gt=0.1, le=20.0, description="the deck's width")
    clearance_m: StrictFloat = Field(0.8, gt=0.05, le=20.0, description="deck underside height")
    deck_m: StrictFloat = Field(0.1, gt=0.01, le=2.0, description="deck thickness")
    pier_m: StrictFloat = Field(0.2, gt=0.01, le=5.0, description="pier thickness along the span")


class BoxOccluder(_OccluderBase):
    """A box, on the ground or raised (`elevation_m`, held by nothing: a sign, a roof)."""

    type: Literal["box"] = Field(description="a box")
    size: tuple[Annotated[StrictFloat, Field(gt=0.0, le=50.0)],
                Annotated[StrictFloat, Field(gt=0.0, le=50.0)],
                Annotated[StrictFloat, Field(gt=0.0, le=50.0)]] = Field(
        (1.0, 1.0, 1.0), description="x, y, z in metres")
    elevation_m: StrictFloat = Field(0.0, ge=0.0, le=50.0, description="height of its underside")


class TubeOccluder(_OccluderBase):
    """A raised tunnel (a hollow box open at both ends) for flying targets."""

    type: Literal["tube"] = Field(description="a raised tunnel")
    length_m: StrictFloat = Field(3.0, gt=0.2, le=50.0, description="along yaw")
    inner_width_m: StrictFloat = Field(1.0, gt=0.05, le=20.0, description="free width inside")
    inner_height_m: StrictFloat = Field(0.8, gt=0.05, le=20.0, description="free height inside")
    elevation_m: StrictFloat = Field(1.0, ge=0.0, le=50.0, description="height of its inner floor")
    wall_m: StrictFloat = Field(0.06, gt=0.005, le=1.0, description="wall thickness")

    @property
    def outer_width_m(self) -> float:
        """Across its walls: its footprint's width."""
        return self.inner_width_m + 2 * self.wall_m


Occluder = Annotated[TreeOccluder | BridgeOccluder | BoxOccluder | TubeOccluder,
                     Field(discriminator="type")]
OCCLUDER_TYPES = ("tree", "bridge", "box", "tube")


class DistractorSpec(StrictModel):
    name: Name = Field(description="unique; queries may click `on` it")
    shape: Literal["box", "cylinder", "sphere", "rc_car", "drone", "brick"] = Field(
        description="a primitive, or a parked copy of a target model")
    position: Point = Field(description="`[x, y]` stands on the ground; `z` lifts its bottom")
    yaw_deg: Degrees = Field(0.0, description="heading")
    size: tuple[Size, ...] = Field(
        (0.3, 0.3, 0.3), min_length=1, max_length=3,
        description="box: full x, y, z; cylinder: radius, height; sphere: radius (ignored "
        "for models)")
    color: Rgb | None = Field(None, description="`[r, g, b]` (default: grey / the model's)")

    @model_validator(mode="after")
    def _check_size(self) -> DistractorSpec:
        need = {"box": 3, "cylinder": 2, "sphere": 1}.get(self.shape)
        if need is not None and len(self.size) < need:
            raise ValueError(f"a {self.shape} needs size with {need} positive value(s)")
        return self


def _check_expect(value: dict[str, Any] | None) -> dict[str, Any] | None:
    if value is not None:
        parse_expect(value)  # raises ValueError naming the metric and the known ones
    return value


ExpectSection = Annotated[dict[str, Any] | None, AfterValidator(_check_expect)]


def _to_rectangle(point: tuple[float, float], centre: tuple[float, ...], yaw_deg: float,
                  half: tuple[float, float]) -> float:
    """Distance on the ground from `point` to a rectangle of half-extents `half` (along and
    across its yaw) centred at `centre`; 0 inside."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    dx, dy = point[0] - centre[0], point[1] - centre[1]
    u, v = abs(c * dx + s * dy) - half[0], abs(-s * dx + c * dy) - half[1]
    return math.hypot(max(u, 0.0), max(v, 0.0))


def _obstacle_distance(obj: TunnelSpec | Occluder | DistractorSpec,
                       point: tuple[float, float]) -> float:
    """How far `point` lies from the object's footprint on the ground (0: under or in it)."""
    if isinstance(obj, TunnelSpec | TubeOccluder):
        half = (obj.length_m / 2, obj.outer_width_m / 2)
        return _to_rectangle(point, obj.position, obj.yaw_deg, half)
    if isinstance(obj, BridgeOccluder):
        return _to_rectangle(point, obj.position, obj.yaw_deg, (obj.length_m / 2,
                                                                 obj.width_m / 2))
    if isinstance(obj, BoxOccluder) or (isinstance(obj, DistractorSpec) and obj.shape == "box"):
        return _to_rectangle(point, obj.position, obj.yaw_deg, (obj.size[0] / 2,
                                                                 obj.size[1] / 2))
    if isinstance(obj, TreeOccluder):
        radius = obj.canopy_radius_m
    elif obj.shape in MODEL_REACH_M:
        radius = MODEL_REACH_M[obj.shape]
    else:  # a cylinder's or a sphere's radius
        radius = obj.size[0]
    return max(0.0, math.hypot(point[0] - obj.position[0], point[1] - obj.position[1])
               - radius)


def _underside_m(obj: TunnelSpec | Occluder | DistractorSpec) -> float:
    """Height of the object's lowest part: what lies below the altitude blocks the climb."""
    if isinstance(obj, BoxOccluder):
        return obj.elevation_m
    if isinstance(obj, TubeOccluder):
        return obj.elevation_m - obj.wall_m
    if isinstance(obj, DistractorSpec):
        return obj.position[2] if len(obj.position) == 3 else 0.0
    return 0.0  # tunnels, bridges (their piers) and trees stand on the ground


class Scenario(StrictModel):
    scenario: ScenarioSection
    world: WorldSection = WorldSection()
    camera: CameraSection = CameraSection()
    vehicle: VehicleSection = VehicleSection()
    targets: list[TargetSpec] = Field(min_length=1)
    tunnels: list[TunnelSpec] = []
    distractors: list[DistractorSpec] = []
    occluders: list[Occluder] = []
    perception: PerceptionConfig = PerceptionConfig()
    tracking: TrackingConfig = TrackingConfig()
    servo: ServoConfig = ServoConfig()
    expect: ExpectSection = Field(
        None, description="pass/fail bounds on summary metrics (fan_sim.expect); "
        "absent: fan's default bounds (docs/metrics.md); empty: none")
    realism: RealismSection = Field(
        RealismSection(), description="latency, camera faults, estimated pose, and a "
        "profile of them (docs/realism.md); default: none of them")
    source: Path | None = Field(None, exclude=True, description="file it was loaded from")

    @model_validator(mode="before")
    @classmethod
    def _source_is_not_a_field(cls, data: Any) -> Any:
        if isinstance(data, dict) and "source" in data:
            raise ValueError("'source' is not a scenario field (it is set to the file loaded)")
        return data

    @model_validator(mode="before")
    @classmethod
    def _realism_profile(cls, data: Any) -> Any:
        """A [realism] profile's settings of other sections (the wind), under the file's."""
        return under_profile(data)

    @model_validator(mode="after")
    def _check_references(self) -> Scenario:
        names = [t.name for t in self.targets] + [t.name for t in self.tunnels]
        names += [d.name for d in self.distractors] + [o.name for o in self.occluders]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"object names must be unique across targets, tunnels, "
                             f"distractors and occluders; repeated: {dup}")
        reserved = sorted(set(names) & set(RESERVED_NAMES))
        if reserved:
            raise ValueError(f"names {reserved} are reserved; choose other names")
        targets = [t.name for t in self.targets]
        if self.scenario.target is not None and self.scenario.target not in targets:
            raise ValueError(f"scenario.target {self.scenario.target!r} is not a target; "
                             f"targets are {targets}")
        known = set(names) | {"ground"}
        width, height = self.camera.width, self.camera.height
        for i, q in enumerate(self.perception.queries):
            if q.box is not None and not (q.box[0] < q.box[2] and q.box[1] < q.box[3]):
                raise ValueError(f"perception.queries[{i}] (label {q.label!r}): box "
                                 f"{list(q.box)} must be [x0, y0, x1, y1] with x0 < x1 and "
                                 f"y0 < y1")
            # As fan_core.preflight checks them against the live camera: a pixel inside
            # the image, a box within it.
            outside = (q.pixel is not None and not (0 <= q.pixel[0] < width
                                                    and 0 <= q.pixel[1] < height)) or (
                q.box is not None and not (q.box[2] <= width and q.box[3] <= height))
            if outside:
                given = q.pixel if q.pixel is not None else q.box or ()
                what = f"{'pixel' if q.pixel is not None else 'box'} {list(given)}"
                raise ValueError(f"perception.queries[{i}] (label {q.label!r}): {what} lies "
                                 f"outside the {width}x{height} camera image ([camera] width "
                                 f"and height); give pixels of the reference frame")
            if q.on is not None and q.on not in known:
                raise ValueError(f"perception.queries[{i}] (label {q.label!r}): on = {q.on!r} "
                                 f"names no object; known: {sorted(known)}")
            if q.on == "ground":
                raise ValueError(f"perception.queries[{i}]: the ground has no centre to click "
                                 f"on; give a ground pixel with pixel = [u, v]")
        target_query = self.perception.target_query
        if target_query is not None and target_query.on is not None:
            if target_query.on != self.target_name:
                raise ValueError(
                    f"perception: the target query (label {target_query.label!r}) clicks on "
                    f"{target_query.on!r}, but the followed target is {self.target_name!r}; "
                    f"set on = {self.target_name!r} or scenario.target = {target_query.on!r}")
        for t in self.targets:
            m = t.motion
            if t.kind == "drone" and isinstance(m, PathMotion):
                top = max(w[2] if len(w) == 3 else (m.height_m or 0.0) for w in m.waypoints)
                if top > self.vehicle.altitude_m - 0.5:
                    raise ValueError(
                        f"target {t.name!r} flies up to {top} m, not below the follower's "
                        f"altitude {self.vehicle.altitude_m} m less 0.5 m; lower its path")
        self._check_vehicle_start_is_clear()
        return self

    def _check_vehicle_start_is_clear(self) -> None:
        """The vehicle stands and climbs where nothing is over or under it: under a roof it
        would never reach its altitude (the run fails at take-off, 30 s later)."""
        v = self.vehicle
        start = (v.start[0], v.start[1])
        for obj in [*self.tunnels, *self.occluders, *self.distractors]:
            if _underside_m(obj) >= v.altitude_m + VEHICLE_HEADROOM_M:
                continue  # above the vehicle's altitude: it flies under it
            gap = _obstacle_distance(obj, start)
            if gap < VEHICLE_REACH_M:
                kind = "tunnel" if isinstance(obj, TunnelSpec) else (
                    "distractor" if isinstance(obj, DistractorSpec) else obj.type)
                where = "under" if gap == 0.0 else f"{gap:.2f} m from"
                raise ValueError(
                    f"vehicle.start {list(v.start)} lies {where} the {kind} {obj.name!r} (at "
                    f"{list(obj.position)}), which is in the vehicle's way at take-off (its "
                    f"frame reaches {VEHICLE_REACH_M} m from its centre); move [vehicle] start "
                    f"or the {kind} to leave at least {VEHICLE_REACH_M} m between them")

    @property
    def target_name(self) -> str:
        """The target the follower follows (metrics compare against it)."""
        return self.scenario.target or self.targets[0].name

    def target(self, name: str) -> TargetSpec:
        for t in self.targets:
            if t.name == name:
                return t
        raise KeyError(f"no target {name!r}; targets are {[t.name for t in self.targets]}")

    @property
    def expectations(self) -> tuple[Expectation, ...]:
        """The `[expect]` bounds, parsed; fan's defaults when the section is absent."""
        return parse_expect(DEFAULT_EXPECT if self.expect is None else self.expect)

    @property
    def expect_source(self) -> str:
        """Where the bounds come from: "scenario" or "defaults"."""
        return "defaults" if self.expect is None else "scenario"

    def follower_config(self) -> FollowerConfig:
        return FollowerConfig(perception=self.perception, tracking=self.tracking,
                              servo=self.servo)


def _format_loc(loc: tuple[Any, ...]) -> str:
    parts: list[str] = []
    for i, item in enumerate(loc):
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif i > 0 and loc[i - 1] == "motion" and item in MOTION_TYPES:
            continue  # pydantic's union tag, not a field the user wrote
        elif i > 1 and loc[i - 2] == "occluders" and item in OCCLUDER_TYPES:
            continue
        else:
            parts.append(("." if parts else "") + str(item))
    return "".join(parts) or "(top level)"


def _format_validation(source: str, err: ValidationError) -> str:
    lines = [f"{source}: invalid scenario ({err.error_count()} problem(s)):"]
    for e in err.errors():
        where = _format_loc(tuple(e["loc"]))
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = "unknown field (typo?); see docs/scenarios.md for the allowed fields"
        elif e["type"] == "missing":
            msg = "required field is missing"
        elif e["type"] in ("union_tag_invalid", "union_tag_not_found"):
            what, types = ("occluder", OCCLUDER_TYPES) if e["loc"][:1] == ("occluders",) \
                else ("motion", MOTION_TYPES)
            msg = (f"{what} type {e['ctx']['tag']} is not one of {', '.join(types)}"
                   if e["type"] == "union_tag_invalid" else
                   f"needs a type: one of {', '.join(types)}")
        got = e.get("input")
        shown = "" if e["type"] in ("missing", "union_tag_not_found") or isinstance(
            got, dict) else f" (got {got!r})"
        lines.append(f"  {where}: {msg}{shown}")
    return "\n".join(lines)


def available_scenarios() -> list[str]:
    return sorted(p.stem for p in scenarios_dir().glob("*.toml"))


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A scenario name (file stem in the scenarios folder) or a path to a TOML file."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix == ".toml" or path.parent != Path("."):
        if not path.is_file():
            raise ScenarioError(f"scenario file {path} not found (give an existing .toml "
                                f"path or one of the names: {', '.join(available_scenarios())})")
        return path
    candidate = scenarios_dir() / f"{text}.toml"
    if not candidate.is_file():
        raise ScenarioError(
            f"scenario {text!r} not found: no file {candidate}; available: "
            f"{', '.join(available_scenarios()) or '(none)'} (or give a path to a .toml file)")
    return candidate


def parse_scenario(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(_format_validation(source, err)) from None


def load_scenario(name_or_path: str | Path = DEFAULT_SCENARIO) -> Scenario:
    """Load and validate a scenario by name (e.g. "rc_car") or path; raises ScenarioError."""
    path = resolve_scenario_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{path}: not valid TOML: {err}") from None
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read: {err.strerror}") from None
    scenario = parse_scenario(data, str(path))
    return scenario.model_copy(update={"source": path})
