"""Sweep files: base scenarios, axes over their fields, grid or random sampling.

    [sweep]
    name = "occlusion"
    scenarios = ["rc_car"]            # names or paths (relative to this file)
    duration_s = 40.0                 # optional: every point's scenario.duration_s
    sampling = "grid"                 # or "random" with samples = N and seed = S
    seeds = [0, 1]                    # optional: every point runs with each seed

    [axes]
    "tunnels.tunnel.length_m" = [0.75, 1.5, 3.0]
    targets.car.motion.speed_mps = [0.75, 1.0, 1.5]   # unquoted: TOML nests it; same thing
    servo.kind = ["p", "pid"]
    "servo.kp" = { range = [0.5, 3.0], num = 4 }    # grid: 4 values; random: uniform

`load_sweep` validates the file like a scenario (every problem at once, each naming the
file and the field) and `SweepSpec.points()` expands it into `Point`s, each a validated
`Scenario`; an axis path that names no field is an error naming the axis and the valid
keys at that level. See docs/sweeps.md.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fan_sim.scenario import Scenario, ScenarioError, load_scenario, parse_scenario
from fan_sim.sweep.fields import FieldPathError, get_field, set_field

Name = Annotated[str, Field(pattern=r"^[A-Za-z][A-Za-z0-9_-]*$", max_length=60)]
SEED_PATH = "scenario.seed"
DURATION_PATH = "scenario.duration_s"
# Keys that make a table under [axes] an axis rather than a level of a dotted path.
AXIS_KEYS = frozenset({"values", "range", "num", "log", "integer"})


class SweepError(ValueError):
    """A sweep (or tune) file is invalid; str() is a message for the user."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class AxisSpec(_Strict):
    """Values of one axis: a list, or a [min, max] range (grid: `num` values spaced
    evenly, geometrically with `log`; random: drawn uniformly, log-uniformly with `log`)."""

    values: list[Any] | None = Field(None, min_length=1)
    range: tuple[float, float] | None = None
    num: int | None = Field(None, ge=2, le=1000)
    log: bool = False
    integer: bool = False

    @model_validator(mode="after")
    def _one_kind(self) -> AxisSpec:
        if (self.values is None) == (self.range is None):
            raise ValueError("give either values = [...] or range = [min, max]")
        if self.range is not None:
            lo, hi = self.range
            if lo > hi:
                raise ValueError(f"range is [min, max], got min {lo} > max {hi}")
            if self.log and lo <= 0:
                raise ValueError(f"a log range needs min > 0, got {lo}")
        elif self.num is not None or self.log or self.integer:
            raise ValueError("num, log and integer go with range = [min, max], not values")
        return self

    @property
    def bounds(self) -> tuple[float, float]:
        if self.range is None:
            raise ValueError("this axis lists values; it has no range")
        return self.range

    def grid(self, where: str) -> list[Any]:
        if self.values is not None:
            return list(self.values)
        if self.num is None:
            raise SweepError(f"{where}: a grid needs the number of values of a range: "
                             f"add num = N (or use sampling = \"random\")")
        lo, hi = self.bounds
        xs = np.geomspace(lo, hi, self.num) if self.log else np.linspace(lo, hi, self.num)
        return [self._cast(float(x)) for x in xs]

    def sample(self, rng: np.random.Generator) -> Any:
        if self.values is not None:
            return self.values[int(rng.integers(len(self.values)))]
        lo, hi = self.bounds
        if self.log:
            x = math.exp(rng.uniform(math.log(lo), math.log(hi)))
        else:
            x = rng.uniform(lo, hi)
        return self._cast(x)

    def _cast(self, x: float) -> float | int:
        return int(round(x)) if self.integer else float(f"{x:.6g}")


class SweepSection(_Strict):
    name: Name
    description: str = ""
    scenarios: list[str] = Field(min_length=1, description="scenario names or .toml paths")
    sampling: Literal["grid", "random"] = "grid"
    samples: int | None = Field(None, ge=1, le=100_000, description="random: points drawn")
    seed: int = Field(0, ge=0, description="random: the sampling seed")
    seeds: list[Annotated[int, Field(ge=0)]] | None = Field(
        None, min_length=1, description="scenario seeds: each point runs with each")
    duration_s: float | None = Field(None, gt=0.0, le=3600.0)
    timeout_s: float = Field(900.0, gt=0.0, description="wall seconds per point")
    record: bool = Field(False, description="write each point's recording.rrd")
    image_every: int = Field(3, ge=1)
    land: bool = Field(True, description="land after following (the metrics exclude it)")

    @model_validator(mode="after")
    def _samples_for_random(self) -> SweepSection:
        if self.sampling == "random" and self.samples is None:
            raise ValueError("sampling = \"random\" needs samples = N")
        if self.sampling == "grid" and self.samples is not None:
            raise ValueError("samples is for sampling = \"random\"; a grid has every "
                             "combination of the axes")
        return self


class PlotsSection(_Strict):
    metrics: list[str] | None = Field(
        None, description="metrics plotted against each axis (default: the main ones)")
    heatmap: list[str] = Field(
        ["reacquired_after_max_s", "tracking_error_mean_m"],
        description="metrics drawn as heatmaps over each pair of numeric axes")
    runs: bool = Field(False, description="also plot every point's run")


class SweepSpec(_Strict):
    sweep: SweepSection
    axes: dict[str, AxisSpec] = {}
    plots: PlotsSection = PlotsSection()
    source: Path | None = Field(None, exclude=True)

    @property
    def where(self) -> str:
        return str(self.source) if self.source else "<sweep>"

    @property
    def axis_paths(self) -> list[str]:
        """The table's parameter columns: the axes, and the seed when `seeds` is given."""
        paths = list(self.axes)
        return paths + [SEED_PATH] if self.sweep.seeds is not None else paths

    def base_scenarios(self) -> list[tuple[str, Scenario]]:
        return [(ref, load_base(ref, self.source, f"{self.where}: sweep.scenarios"))
                for ref in self.sweep.scenarios]

    def combinations(self) -> list[dict[str, Any]]:
        """Axis values of each point (before seeds and base scenarios), in a fixed order."""
        if self.sweep.sampling == "grid":
            values = [axis.grid(f"{self.where}: axes.{path}") for path, axis in self.axes.items()]
            return [dict(zip(self.axes, combo, strict=True))
                    for combo in itertools.product(*values)]
        rng = np.random.default_rng(self.sweep.seed)
        return [{path: axis.sample(rng) for path, axis in self.axes.items()}
                for _ in range(self.sweep.samples or 0)]

    def points(self) -> list[Point]:
        """Every point: base scenarios x combinations x seeds, each scenario validated."""
        bases = self.base_scenarios()
        seeds: list[int | None] = list(self.sweep.seeds) if self.sweep.seeds else [None]
        points: list[Point] = []
        for ref, base in bases:
            for combo in self.combinations():
                for seed in seeds:
                    params = dict(combo)
                    if seed is not None:
                        params[SEED_PATH] = seed
                    if self.sweep.duration_s is not None:
                        params.setdefault(DURATION_PATH, self.sweep.duration_s)
                    scenario = apply_params(base, params, self.where, ref)
                    shown = {p: get_field(scenario.model_dump(), p) for p in self.axis_paths}
                    points.append(Point(len(points), point_id(scenario, self.sweep.land),
                                        ref, shown, scenario))
        _check_unique(points, self.where)
        return points


@dataclass(frozen=True)
class Point:
    """One run of a sweep: its position, stable id, base scenario and axis values."""

    index: int
    point_id: str
    base: str
    params: dict[str, Any]
    scenario: Scenario


def point_id(scenario: Scenario, land: bool = True) -> str:
    """A stable id from the point's resolved scenario: the same run gets the same id
    whatever the order of the axes, and fields left at their defaults do not count (a
    new scenario field with a default does not change existing ids)."""
    data = scenario.model_dump(mode="json", exclude_defaults=True)
    text = json.dumps({"scenario": data, "land": land}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def load_base(ref: str, spec_source: Path | None, where: str) -> Scenario:
    """A scenario by name, or by path relative to the sweep file (or the working folder)."""
    candidates = []
    path = Path(ref)
    if spec_source is not None and not path.is_absolute() and (
            path.suffix == ".toml" or path.parent != Path(".")):
        candidates.append(spec_source.parent / path)
    try:
        for c in candidates:
            if c.is_file():
                return load_scenario(c)
        return load_scenario(ref)
    except ScenarioError as err:
        raise SweepError(f"{where}: {err}") from None


def apply_params(base: Scenario, params: dict[str, Any], where: str, ref: str) -> Scenario:
    """`base` with each dotted path set to its value, validated again."""
    data = base.model_dump()
    for path, value in params.items():
        try:
            set_field(data, path, value)
        except FieldPathError as err:
            raise SweepError(f"{where}: axis {path!r} (scenario {ref}): {err}") from None
    shown = ", ".join(f"{p} = {v!r}" for p, v in params.items())
    try:
        scenario = parse_scenario(data, f"{where}: the point {shown} (scenario {ref})")
    except ScenarioError as err:
        raise SweepError(str(err)) from None
    return scenario.model_copy(update={"source": base.source})


def _check_unique(points: list[Point], where: str) -> None:
    seen: dict[str, Point] = {}
    for p in points:
        if p.point_id in seen:
            first = seen[p.point_id]
            raise SweepError(
                f"{where}: points {first.index} ({first.params}) and {p.index} ({p.params}) "
                f"of scenario {p.base} are the same run; remove the repeated axis value")
        seen[p.point_id] = p


def flatten_axes(node: Any, where: str, prefix: str = "") -> dict[str, Any]:
    """[axes] as written (dotted keys quoted or nested by TOML) -> {dotted path: axis}."""
    if not isinstance(node, dict):
        raise SweepError(f"{where}: [axes] must be a table of field paths")
    out: dict[str, Any] = {}
    for key, value in node.items():
        path = f"{prefix}.{key}" if prefix else key
        if isinstance(value, list):
            out[path] = {"values": value}
        elif isinstance(value, dict) and value and set(value) <= AXIS_KEYS:
            out[path] = value
        elif isinstance(value, dict) and value:
            out.update(flatten_axes(value, where, path))
        else:
            raise SweepError(f"{where}: axes.{path}: give a list of values, e.g. "
                             f"{path} = [1.0, 2.0], or a range, {path} = "
                             f"{{ range = [1.0, 2.0], num = 3 }} (got {value!r})")
    return out


def format_validation(where: str, what: str, err: ValidationError) -> str:
    lines = [f"{where}: invalid {what} ({err.error_count()} problem(s)):"]
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"]) or "(top level)"
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = "unknown field (typo?); see docs/sweeps.md for the allowed fields"
        elif e["type"] == "missing":
            msg = "required field is missing"
        got = e.get("input")
        shown = "" if e["type"] == "missing" or isinstance(got, dict) else f" (got {got!r})"
        lines.append(f"  {loc}: {msg}{shown}")
    return "\n".join(lines)


def read_toml(path: Path, what: str) -> dict[str, Any]:
    if not path.is_file():
        raise SweepError(f"{what} file {path} not found")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise SweepError(f"{path}: not valid TOML: {err}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise SweepError(f"{path}: cannot read: {err}") from None


def parse_sweep(data: dict[str, Any], where: str = "<sweep>",
                source: Path | None = None) -> SweepSpec:
    data = dict(data)
    if "source" in data:
        raise SweepError(f"{where}: 'source' is not a sweep field")
    if "axes" in data:
        data["axes"] = flatten_axes(data["axes"], where)
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as err:
        raise SweepError(format_validation(where, "sweep", err)) from None
    if SEED_PATH in spec.axes and spec.sweep.seeds is not None:
        raise SweepError(f"{where}: give the seeds either as sweep.seeds or as the axis "
                         f"{SEED_PATH}, not both")
    spec = spec.model_copy(update={"source": source})
    spec.points()  # every axis path and every point's scenario checked up front
    return spec


def load_sweep(path: Path) -> SweepSpec:
    """Read and validate a sweep file; raises SweepError with a message for the user."""
    return parse_sweep(read_toml(path, "sweep"), str(path), path)
