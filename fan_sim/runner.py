"""A closed-loop run in simulation: the mission of fan_core (fan_core.mission) flown with
the simulator's frame source and clock, observed by metrics and the recording.

One run: check the inputs, take off, encode the scenario's queries on a reference frame
at altitude, follow for the scenario's duration, land, and write summary.json,
trace.parquet (per-frame rows for `fan plot`) and recording.rrd. The loop is
single-threaded and paced by simulated time only, so it runs as fast as the machine
allows and gives the same result for the same scenario and seed.

Vehicles: "sim" is the world's in-process quadrotor; "px4" is PX4 SITL in lockstep, found
through the entry point group `fan.vehicles` (name `px4`, provided by the sitl package),
so fan_sim never imports sitl.
"""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from functools import partial
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Literal, get_args

from pydantic import BaseModel, ValidationError

from fan_core.config import (
    DescriptorName,
    DetectorName,
    Dtype,
    RedetectionName,
    SegmenterName,
    ServoKind,
)
from fan_core.mission import Mission, MissionError, MissionOptions
from fan_core.perception.factory import PerceptionModels, build_models
from fan_core.preflight import check_models, check_queries
from fan_core.stop import Interrupted, StopRequest
from fan_core.vehicle.base import Vehicle
from fan_sim.expect import expectation_summary
from fan_sim.metrics import MetricsRecorder
from fan_sim.observers import ProgressBar, RecordingObserver, SimObserver, SimObservers
from fan_sim.operator import SimulatedOperator, resolve_object_queries
from fan_sim.realism.config import switch_profile
from fan_sim.realism.profiles import ProfileName
from fan_sim.realism.rig import Rig, build_rig
from fan_sim.recording import Recorder, scene_objects
from fan_sim.scenario import Scenario, ScenarioError
from fan_sim.trace import TRACE_FILE, TraceRecorder
from fan_sim.world import World

TAKEOFF_TIMEOUT_S = 30.0
LANDING_TIMEOUT_S = 30.0
VEHICLE_ENTRY_POINTS = "fan.vehicles"

VehicleKind = Literal["sim", "px4"]


class RunError(MissionError):
    """The run could not proceed (take-off failed, target not in view, ...)."""


class VehicleUnavailable(RuntimeError):
    """The vehicle asked for is not installed; the message says how to install it."""


def default_watchdog_s(duration_s: float) -> float:
    """Wall-clock limit of a run: ten times its simulated time budget (following plus
    the take-off and landing timeouts) and a minute, so a run slower than a tenth of
    real time (a hang, a stuck bridge) ends instead of running on."""
    return 60.0 + 10.0 * (duration_s + TAKEOFF_TIMEOUT_S + LANDING_TIMEOUT_S)


@dataclass(frozen=True)
class RunOptions:
    controller: ServoKind | None = None
    duration_s: float | None = None
    seed: int | None = None
    vehicle: VehicleKind = "sim"
    px4_build: Path | None = None
    descriptor: DescriptorName | None = None
    detector: DetectorName | None = None
    checkpoint: Path | None = None
    segmenter: SegmenterName | None = None
    segmenter_checkpoint: Path | None = None
    device: str | None = None
    dtype: Dtype | None = None
    redetection: RedetectionName | None = None
    realism: ProfileName | None = None  # a [realism] profile under the scenario's fields
    record: bool = True
    image_every: int = 3
    progress: bool = True
    land: bool = True
    watchdog_s: float | None = None  # wall-clock limit; None: default_watchdog_s(duration)
    stop: StopRequest | None = None  # set it (e.g. from a signal handler) to end the run


@dataclass
class RunResult:
    summary: dict[str, Any]
    out_dir: Path
    completed: bool


# Where each override lands in the scenario, and the command-line flag that sets it.
_OVERRIDES: dict[str, tuple[str, str, str]] = {
    "controller": ("servo", "kind", "--controller"),
    "duration_s": ("scenario", "duration_s", "--duration"),
    "seed": ("scenario", "seed", "--seed"),
    "redetection": ("tracking", "redetection", "--redetection"),
    **{key: ("perception", key, "--" + key.replace("_", "-"))
       for key in ("descriptor", "detector", "checkpoint", "segmenter", "segmenter_checkpoint",
                   "device", "dtype")},
}


def apply_options(scenario: Scenario, options: RunOptions) -> Scenario:
    """The scenario with the command-line overrides applied (and validated again); a bad
    value raises ScenarioError naming the flag."""
    data = scenario.model_dump()
    if options.realism is not None:
        defaults = {name: info.default.model_dump() for name, info in
                    type(scenario).model_fields.items() if isinstance(info.default, BaseModel)}
        data = switch_profile(data, options.realism, defaults)
    given = {key: getattr(options, key) for key in _OVERRIDES
             if getattr(options, key) is not None}
    for key, value in given.items():
        section, field_name, _ = _OVERRIDES[key]
        data[section][field_name] = value
    try:
        updated = type(scenario).model_validate(data)
    except ValidationError as err:
        raise ScenarioError(_override_error(err, given)) from None
    return updated.model_copy(update={"source": scenario.source})


def _override_error(err: ValidationError, given: dict[str, Any]) -> str:
    flags = {(_OVERRIDES[k][0], _OVERRIDES[k][1]): (_OVERRIDES[k][2], v) for k, v in given.items()}
    lines = []
    for e in err.errors():
        loc = tuple(str(x) for x in e["loc"][:2])
        flag, value = flags.get(loc, (".".join(loc), e.get("input")))  # type: ignore[arg-type]
        lines.append(f"{flag} {value}: {e['msg'].removeprefix('Value error, ')}")
    return "; ".join(lines)


def vehicle_session_factory(name: str) -> Callable[..., Any]:
    """The session class registered for vehicle `name` in the entry point group
    `fan.vehicles` (px4: sitl.session:Px4Session(port, run_dir, build_dir))."""
    found = [ep for ep in entry_points(group=VEHICLE_ENTRY_POINTS) if ep.name == name]
    if not found:
        raise VehicleUnavailable(
            f"--vehicle {name} needs the {name!r} entry point of group "
            f"{VEHICLE_ENTRY_POINTS!r} (the sitl package), which is not installed; run "
            f"`pip install -e .` in the fan repository, which installs sitl with it")
    try:
        factory: Callable[..., Any] = found[0].load()
    except ImportError as exc:
        raise VehicleUnavailable(
            f"--vehicle {name}: entry point {found[0].value!r} cannot be imported ({exc}); "
            f"is sitl installed? run `pip install -e .` in the fan repository") from exc
    return factory


def _preflight_vehicle(factory: Callable[..., Any] | None, options: RunOptions) -> None:
    """A session's own check of its inputs (PX4's build folder), before --out is written."""
    check = getattr(factory, "preflight", None)
    if check is None:
        return
    try:
        check(options.px4_build)
    except (OSError, RuntimeError) as exc:
        raise VehicleUnavailable(f"--vehicle {options.vehicle}: {exc}") from exc


def run_scenario(scenario: Scenario, out_dir: Path, options: RunOptions | None = None
                 ) -> RunResult:
    """Fly `scenario` in closed loop; write summary.json and recording.rrd.

    Bad inputs (an override, a query's file or pixel, a missing vehicle, a bad
    checkpoint) raise before anything is written. From then on the summary is written
    whatever happens (an error, a stop, Ctrl-C), with `completed` false when the run did
    not finish; an exception then propagates.
    """
    options = options or RunOptions()
    scenario = apply_options(scenario, options)
    cam, queries = scenario.camera, scenario.perception.queries
    check_queries(queries, (cam.width, cam.height), _base_dir(scenario), object_queries=True)
    factory = vehicle_session_factory("px4") if options.vehicle == "px4" else None
    _preflight_vehicle(factory, options)
    models = build_models(scenario.follower_config())  # a bad checkpoint fails here
    check_models(queries, models)
    out_dir.mkdir(parents=True, exist_ok=True)
    run = _SimRun(scenario, options, out_dir)
    try:
        run.fly(factory, models)
    except Interrupted as exc:  # a signal before the mission polled for stops
        run.stopped = signal.Signals(exc.signum).name
        raise
    except BaseException as exc:
        run.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        raise
    finally:
        # Whatever happened, keep what was measured.
        summary = run.summary()
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        run.trace.write(out_dir / TRACE_FILE)
    return RunResult(summary, out_dir, run.completed)


def _base_dir(scenario: Scenario) -> Path | None:
    return scenario.source.parent if scenario.source is not None else None


class _SimRun:
    """One run's pieces, kept so the summary can be written at any point."""

    def __init__(self, scenario: Scenario, options: RunOptions, out_dir: Path) -> None:
        self.scenario = scenario
        self.options = options
        self.out_dir = out_dir
        self.metrics = MetricsRecorder(target_name=scenario.target_name)
        self.trace = TraceRecorder.for_scenario(scenario, out_dir / TRACE_FILE)
        self.world: World | None = None
        self.mission: Mission | None = None
        self.operator: SimulatedOperator | None = None
        self.rig: Rig | None = None
        self.completed = False
        self.error: str | None = None
        self.stopped: str | None = None
        self.started = time.perf_counter()
        self.ended: float | None = None

    def fly(self, factory: Callable[..., Any] | None, models: PerceptionModels) -> None:
        sc, options = self.scenario, self.options
        config = sc.follower_config()
        with ExitStack() as stack:
            world = self.world = stack.enter_context(
                World(sc, external_motors=options.vehicle == "px4"))
            world.reset()
            sim_observers: list[SimObserver] = [self.metrics, self.trace]
            if options.record:
                recorder = Recorder(self.out_dir / "recording.rrd", run_name=_run_name(sc, options),
                                    image_every=options.image_every)
                stack.callback(recorder.close)
                recorder.log_scene(scene_objects(world))
                sim_observers.append(RecordingObserver(recorder, sc.target_name))
            self.started = time.perf_counter()  # wall time counts from a built world
            vehicle = stack.enter_context(_vehicle_for(world, self.out_dir, options, factory))
            rig = self.rig = build_rig(sc, world, vehicle, px4=options.vehicle == "px4")
            source = rig.source
            self.operator = SimulatedOperator(source, sc.target_name)
            progress = ProgressBar(sc.scenario.duration_s, sc.scenario.name, options.progress)
            stack.callback(progress.close)
            self.mission = Mission(
                rig.vehicle, source, rig.clock, config, self._mission_options(world),
                mount=world.mount,
                observers=[SimObservers(world, source, sim_observers), self.operator,
                           progress, *([rig.observer] if rig.observer else [])],
                resolve_queries=partial(resolve_object_queries, world), models=models,
                stop=options.stop)
            try:
                report = self.mission.run()
            finally:
                self.ended = time.perf_counter()
            self.completed = report.completed

    def _mission_options(self, world: World) -> MissionOptions:
        sc, options = self.scenario, self.options
        duration = sc.scenario.duration_s
        return MissionOptions(
            altitude_m=sc.vehicle.altitude_m, duration_s=duration,
            takeoff_timeout_s=TAKEOFF_TIMEOUT_S, landing_timeout_s=LANDING_TIMEOUT_S,
            # Poll the vehicle once a frame; a period beyond a second would step the
            # world for that long without a look (a camera rate no scenario should have).
            poll_interval_s=min(world.frame_period, 1.0),
            land=options.land, land_on_abort=False,  # nothing to bring down safely here
            wall_limit_s=options.watchdog_s or default_watchdog_s(duration),
            query_base_dir=_base_dir(sc))

    def summary(self) -> dict[str, Any]:
        sc = self.scenario
        wall = (self.ended or time.perf_counter()) - self.started
        sim_time = self.world.time if self.world is not None else 0.0
        report = self.mission.report if self.mission is not None else None
        start = report.follow_started_s if report is not None else None
        end = report.follow_ended_s if report is not None else None
        followed = (end if end is not None else sim_time) - start if start is not None else 0.0
        head: dict[str, Any] = {
            "scenario": sc.scenario.name,
            "seed": sc.scenario.seed,
            "controller": sc.servo.kind,
            "descriptor": sc.perception.descriptor,
            "detector": sc.perception.detector,
            "vehicle": self.options.vehicle,
            "completed": self.completed,
            "stopped": report.stopped if report is not None and report.stopped
            else self.stopped,
            "error": self.error,
            "sim_duration_s": round(sim_time, 4),
            "follow_duration_s": round(followed, 4),
            "wall_time_s": round(wall, 3),
            "real_time_factor": round(sim_time / wall, 3) if wall else 0.0,
            "follower_states": dict(report.follower_states) if report is not None else {},
            "operator_clicks": self.operator.clicks if self.operator is not None else 0,
        }
        if report is not None and report.frames:
            head.update(self.metrics.summary())
        if self.rig is not None and self.rig.summary is not None:
            head["realism"] = self.rig.summary()
        head.update(expectation_summary(sc.expectations, head))  # the [expect] verdict
        head["expect_source"] = sc.expect_source
        return head


def _run_name(scenario: Scenario, options: RunOptions) -> str:
    """The recording's name in the viewer: tells two runs of a scenario apart."""
    return (f"{scenario.scenario.name} ({scenario.servo.kind}, seed {scenario.scenario.seed}, "
            f"{options.vehicle})")


@contextmanager
def _vehicle_for(world: World, out_dir: Path, options: RunOptions,
                 factory: Callable[..., Any] | None) -> Iterator[Vehicle]:
    if factory is None:
        yield world.vehicle
        return
    # The world is the motor and IMU port PX4 flies through.
    with factory(world, out_dir / "px4", options.px4_build) as session:
        world.set_stepper(session.step)
        yield session.vehicle


def format_summary(summary: dict[str, Any]) -> str:
    """A small table for the terminal."""
    rows = [(k, v) for k, v in summary.items()
            if v is not None and not isinstance(v, (dict, list))]
    occl = summary.get("occlusions", [])
    width = max(len(k) for k, _ in rows)
    lines = [f"{k:<{width}}  {_fmt(v)}" for k, v in rows]
    for i, o in enumerate(occl):
        re = o["reacquired_after_s"]
        lines.append(f"{'occlusion ' + str(i + 1):<{width}}  {o['start_s']:.2f}-"
                     f"{(o['end_s'] or float('nan')):.2f} s, reacquired after "
                     f"{'never' if re is None else f'{re:.2f} s'}")
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def choices(literal: Any) -> tuple[str, ...]:
    """The values of a Literal type, for a command line's choices."""
    return tuple(str(v) for v in get_args(literal))
