"""Scenario files: the world, its targets and their motion, the vehicle, the follower.

A scenario is a TOML file (see docs/scenarios.md for every field). `load_scenario`
reads it into the pydantic models below; any problem (missing file, bad TOML, a
missing or mistyped field, a reference to an object that does not exist) raises one
`ScenarioError` whose message names the file, the field and what is allowed, ready to
print to a user without a traceback.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

import tomllib
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    model_validator,
)

from fan_core.config import FollowerConfig, PerceptionConfig, ServoConfig, TrackingConfig
from fan_sim.expect import Expectation, parse_expect
from fan_sim.paths import scenarios_dir

DEFAULT_SCENARIO = "rc_car"

# Names that queries may use with `on` besides the scenario's own objects.
RESERVED_NAMES = ("ground", "vehicle")

Name = Annotated[str, Field(pattern=r"^[A-Za-z][A-Za-z0-9_-]*$", max_length=40)]
Vec2 = tuple[float, float]


def _check_point(value: tuple[float, ...]) -> tuple[float, ...]:
    if len(value) not in (2, 3):
        raise ValueError(f"a point is [x, y] or [x, y, z] in metres, got {len(value)} value(s)")
    return value


Point = Annotated[tuple[float, ...], AfterValidator(_check_point)]
Rgb = tuple[
    Annotated[float, Field(ge=0, le=1)],
    Annotated[float, Field(ge=0, le=1)],
    Annotated[float, Field(ge=0, le=1)],
]
PositiveRange = tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]]


class ScenarioError(ValueError):
    """A scenario could not be found or is invalid; str() is a message for the user."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _check_range(value: tuple[float, float], what: str) -> None:
    if value[0] > value[1]:
        raise ValueError(f"{what} is a [min, max] range, got min {value[0]} > max {value[1]}")


class ScenarioSection(_Strict):
    name: Name
    seed: int = Field(0, ge=0)
    duration_s: float = Field(gt=0.0, le=3600.0)
    description: str = ""
    target: Name | None = Field(
        None, description="the target the follower follows; default: the first target"
    )


class WorldSection(_Strict):
    physics_rate_hz: float = Field(250.0, ge=250.0, le=5000.0)
    control_rate_hz: float = Field(250.0, ge=50.0, le=5000.0)
    ground_size_m: float = Field(40.0, gt=2.0, le=500.0, description="side of the square ground")
    shadows: bool = False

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


class CameraSection(_Strict):
    width: int = Field(320, ge=16, le=1920)
    height: int = Field(240, ge=16, le=1440)
    fovy_deg: float = Field(60.0, gt=5.0, lt=150.0, description="vertical field of view")
    rate_hz: float = Field(30.0, gt=0.0, le=250.0)


class VehicleSection(_Strict):
    start: Vec2 = (0.0, 0.0)
    altitude_m: float = Field(4.0, ge=0.5, le=100.0, description="take-off altitude above start")
    yaw_deg: float = Field(0.0, ge=-360.0, le=360.0, description="ENU: 0 = east, CCW positive")
    motor_time_constant_s: float = Field(0.02, ge=0.0, le=0.5, description="0 = no motor lag")
    command_timeout_s: float = Field(0.5, gt=0.0, le=10.0)
    max_speed_mps: float = Field(5.0, gt=0.0, le=20.0)
    max_tilt_deg: float = Field(35.0, gt=5.0, le=60.0)
    takeoff_speed_mps: float = Field(1.5, gt=0.0, le=5.0)
    land_speed_mps: float = Field(0.7, gt=0.0, le=3.0)


class StillMotion(_Strict):
    type: Literal["still"]
    position: Point
    yaw_deg: float = 0.0


class PathMotion(_Strict):
    """Along waypoints (a closed loop by default) with a speed profile.

    The speed is `speed_mps`, reached at `accel_mps2` after waiting until `start_s`,
    unless `speed_profile` gives (time_s, speed_mps) points, linear in between and held
    after the last one (zero before the first).
    """

    type: Literal["path"]
    waypoints: list[Point] = Field(min_length=2)
    closed: bool = True
    interpolation: Literal["spline", "linear"] = "spline"
    height_m: float | None = Field(
        None, ge=0.0, description="z of 2-D waypoints; default: on the ground (drone: required)"
    )
    speed_mps: float = Field(1.0, ge=0.0, le=30.0)
    start_s: float = Field(0.0, ge=0.0)
    accel_mps2: float = Field(1.0, gt=0.0, le=50.0)
    speed_profile: list[Vec2] | None = None

    @model_validator(mode="after")
    def _check(self) -> PathMotion:
        if self.closed and len(self.waypoints) < 3:
            raise ValueError("a closed path needs at least 3 waypoints")
        for a, b in zip(self.waypoints, self.waypoints[1:], strict=False):
            if math.dist(a[:2], b[:2]) < 1e-6 and (len(a) < 3 or len(b) < 3 or a[2] == b[2]):
                raise ValueError(
                    f"consecutive waypoints {list(a)} and {list(b)} are the same point")
        if self.speed_profile is not None:
            times = [p[0] for p in self.speed_profile]
            if not self.speed_profile:
                raise ValueError("speed_profile needs at least one [time_s, speed_mps] point")
            if times[0] < 0 or any(t1 <= t0 for t0, t1 in zip(times, times[1:], strict=False)):
                raise ValueError(f"speed_profile times must be >= 0 and increasing, got {times}")
            if any(p[1] < 0 for p in self.speed_profile):
                raise ValueError("speed_profile speeds must be >= 0")
        return self


class BurstsMotion(_Strict):
    """Moved by hand: still, then pushed a random distance in a random direction over a
    short time, again and again, inside `area`. Random draws come from the scenario seed."""

    type: Literal["bursts"]
    start: Vec2
    yaw_deg: float = 0.0
    area: tuple[float, float, float, float] = Field(description="x_min, y_min, x_max, y_max")
    first_s: float = Field(3.0, ge=0.0, description="time of the first push")
    pause_s: PositiveRange = (2.0, 5.0)
    push_s: PositiveRange = (0.5, 1.5)
    distance_m: PositiveRange = (0.3, 1.2)
    turn_deg: float = Field(45.0, ge=0.0, le=180.0, description="largest turn per push")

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
        if self.push_s[0] <= 0:
            raise ValueError("push_s must be > 0")
        return self


Motion = Annotated[StillMotion | PathMotion | BurstsMotion, Field(discriminator="type")]
MOTION_TYPES = ("still", "path", "bursts")


class TargetSpec(_Strict):
    name: Name
    kind: Literal["rc_car", "drone", "brick"]
    motion: Motion
    color: Rgb | None = Field(None, description="overrides the main colour of the model")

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


class TunnelSpec(_Strict):
    name: Name = "tunnel"
    position: Vec2 = Field(description="centre of the tunnel on the ground")
    yaw_deg: float = Field(0.0, description="direction of the tunnel's axis, ENU")
    length_m: float = Field(2.0, gt=0.1, le=50.0)
    inner_width_m: float = Field(0.6, gt=0.05, le=10.0)
    inner_height_m: float = Field(0.35, gt=0.05, le=10.0)
    wall_m: float = Field(0.06, gt=0.005, le=1.0)
    color: Rgb = (0.50, 0.50, 0.56)


class DistractorSpec(_Strict):
    name: Name
    shape: Literal["box", "cylinder", "sphere", "rc_car", "drone", "brick"]
    position: Point
    yaw_deg: float = 0.0
    size: tuple[float, ...] = Field(
        (0.3, 0.3, 0.3), description="box: x, y, z; cylinder: radius, height; sphere: radius"
    )
    color: Rgb | None = None

    @model_validator(mode="after")
    def _check_size(self) -> DistractorSpec:
        need = {"box": 3, "cylinder": 2, "sphere": 1}.get(self.shape)
        if need is not None and (len(self.size) < need or any(s <= 0 for s in self.size[:need])):
            raise ValueError(f"a {self.shape} needs size with {need} positive value(s)")
        return self


def _check_expect(value: dict[str, Any]) -> dict[str, Any]:
    parse_expect(value)  # raises ValueError naming the metric and the known ones
    return value


ExpectSection = Annotated[dict[str, Any], AfterValidator(_check_expect)]


class Scenario(_Strict):
    scenario: ScenarioSection
    world: WorldSection = WorldSection()
    camera: CameraSection = CameraSection()
    vehicle: VehicleSection = VehicleSection()
    targets: list[TargetSpec] = Field(min_length=1)
    tunnels: list[TunnelSpec] = []
    distractors: list[DistractorSpec] = []
    perception: PerceptionConfig = PerceptionConfig()
    tracking: TrackingConfig = TrackingConfig()
    servo: ServoConfig = ServoConfig()
    expect: ExpectSection = Field(
        default_factory=dict, description="pass/fail bounds on summary metrics (fan_sim.expect)")
    source: Path | None = Field(None, exclude=True, description="file it was loaded from")

    @model_validator(mode="before")
    @classmethod
    def _source_is_not_a_field(cls, data: Any) -> Any:
        if isinstance(data, dict) and "source" in data:
            raise ValueError("'source' is not a scenario field (it is set to the file loaded)")
        return data

    @model_validator(mode="after")
    def _check_references(self) -> Scenario:
        names = [t.name for t in self.targets] + [t.name for t in self.tunnels]
        names += [d.name for d in self.distractors]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"object names must be unique across targets, tunnels and "
                             f"distractors; repeated: {dup}")
        reserved = sorted(set(names) & set(RESERVED_NAMES))
        if reserved:
            raise ValueError(f"names {reserved} are reserved; choose other names")
        targets = [t.name for t in self.targets]
        if self.scenario.target is not None and self.scenario.target not in targets:
            raise ValueError(f"scenario.target {self.scenario.target!r} is not a target; "
                             f"targets are {targets}")
        known = set(names) | {"ground"}
        for i, q in enumerate(self.perception.queries):
            if q.on is not None and q.on not in known:
                raise ValueError(f"perception.queries[{i}] (label {q.label!r}): on = {q.on!r} "
                                 f"names no object; known: {sorted(known)}")
            if q.on == "ground":
                raise ValueError(f"perception.queries[{i}]: the ground has no centre to click "
                                 f"on; give a ground pixel with pixel = [u, v]")
        target_query = next((q for q in self.perception.queries
                             if q.label == self.perception.target_label), None)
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
        return self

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
        """The `[expect]` bounds, parsed (empty when the section is absent)."""
        return parse_expect(self.expect)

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
        elif e["type"] == "union_tag_invalid":
            msg = f"motion type {e['ctx']['tag']} is not one of {', '.join(MOTION_TYPES)}"
        elif e["type"] == "union_tag_not_found":
            msg = f"needs a type: one of {', '.join(MOTION_TYPES)}"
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
