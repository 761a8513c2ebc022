"""The closed loop: simulated world -> camera frames -> fan_core follower -> vehicle.

One run: take off, encode the scenario's queries on a reference frame at altitude,
follow for the scenario's duration, land, and write summary.json and recording.rrd.
The loop is single-threaded and paced by simulated time only, so it runs as fast as
the machine allows and gives the same result for the same scenario and seed.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from tqdm import tqdm

from fan_core.config import QuerySpec
from fan_core.follower import Follower, FollowerState, FollowerStep
from fan_core.perception.factory import build_models, build_pipeline
from fan_core.vehicle.base import Vehicle
from fan_sim.metrics import MetricsRecorder
from fan_sim.recording import Recorder
from fan_sim.scenario import Scenario
from fan_sim.world import SimFrame, TargetTruth, World

TAKEOFF_TIMEOUT_S = 30.0
LANDING_TIMEOUT_S = 30.0


class RunError(RuntimeError):
    """The run could not proceed (take-off failed, target not in view, ...)."""


@dataclass(frozen=True)
class RunOptions:
    controller: Literal["p", "pid"] | None = None
    duration_s: float | None = None
    seed: int | None = None
    vehicle: Literal["sim", "px4"] = "sim"
    px4_build: Path | None = None
    descriptor: str | None = None
    detector: str | None = None
    checkpoint: Path | None = None
    segmenter: str | None = None
    segmenter_checkpoint: Path | None = None
    device: str | None = None
    dtype: str | None = None
    record: bool = True
    image_every: int = 3
    progress: bool = True
    land: bool = True


@dataclass
class RunResult:
    summary: dict[str, Any]
    out_dir: Path
    completed: bool


def apply_options(scenario: Scenario, options: RunOptions) -> Scenario:
    """The scenario with the command-line overrides applied (and validated again)."""
    data = scenario.model_dump()
    if options.controller is not None:
        data["servo"]["kind"] = options.controller
    if options.duration_s is not None:
        data["scenario"]["duration_s"] = options.duration_s
    if options.seed is not None:
        data["scenario"]["seed"] = options.seed
    for key in ("descriptor", "detector", "checkpoint", "segmenter", "segmenter_checkpoint",
                "device", "dtype"):
        if getattr(options, key) is not None:
            data["perception"][key] = getattr(options, key)
    updated = type(scenario).model_validate(data)
    return updated.model_copy(update={"source": scenario.source})


def run_scenario(scenario: Scenario, out_dir: Path, options: RunOptions | None = None
                 ) -> RunResult:
    """Fly `scenario` in closed loop; write summary.json and recording.rrd.

    The summary is written whatever happens (an error, Ctrl-C), with `completed` false
    when the run did not finish; the exception then propagates.
    """
    options = options or RunOptions()
    scenario = apply_options(scenario, options)
    out_dir.mkdir(parents=True, exist_ok=True)
    with World(scenario, external_motors=options.vehicle == "px4") as world:
        world.reset()
        recorder = Recorder(out_dir / "recording.rrd", run_name=scenario.scenario.name,
                            image_every=options.image_every) if options.record else None
        loop = ClosedLoop(scenario, world, recorder, options)
        started = time.perf_counter()
        completed = False
        try:
            with _vehicle_for(world, out_dir, options) as vehicle:
                loop.run(vehicle)
            completed = True
        finally:
            # Whatever happened, keep what was measured: the summary and the recording.
            summary = loop.summary(time.perf_counter() - started, completed)
            (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
            if recorder is not None:
                recorder.close()
    return RunResult(summary, out_dir, completed)


@contextmanager
def _vehicle_for(world: World, out_dir: Path, options: RunOptions) -> Iterator[Vehicle]:
    if options.vehicle == "sim":
        yield world.vehicle
        return
    from sitl.session import Px4Session  # only with --vehicle px4: keeps sitl optional

    with Px4Session(world, out_dir / "px4", options.px4_build) as session:
        world.set_stepper(session.step)
        yield session.vehicle


class SimulatedOperator:
    """The human in the loop, simulated: when the pipeline waits for a click (tracking
    level "human"), click on the target's centre once it has been in plain view for
    `reaction_s` of simulated time."""

    def __init__(self, reaction_s: float = 0.5, min_pixels: int = 30) -> None:
        self.reaction_s = reaction_s
        self.min_pixels = min_pixels
        self.clicks = 0
        self._visible_since: float | None = None

    def observe(self, pipeline: object, truth: TargetTruth, t: float) -> None:
        waiting = getattr(pipeline, "waiting_for_human", False)
        visible = (truth.center_px is not None and not truth.occluded
                   and (truth.pixel_count or 0) >= self.min_pixels)
        if not (waiting and visible):
            self._visible_since = None
            return
        if self._visible_since is None:
            self._visible_since = t
        if t - self._visible_since >= self.reaction_s and truth.center_px is not None:
            u, v = truth.center_px
            pipeline.provide_click(u, v)  # type: ignore[attr-defined]
            self.clicks += 1
            self._visible_since = None


class ClosedLoop:
    """Takes off, encodes queries, follows, lands; records metrics as it goes."""

    def __init__(self, scenario: Scenario, world: World, recorder: Recorder | None,
                 options: RunOptions) -> None:
        self.scenario = scenario
        self.world = world
        self.recorder = recorder
        self.options = options
        self.metrics = MetricsRecorder()
        self.follow_started_s: float | None = None
        self.follow_ended_s: float | None = None
        self.frame_period = 1.0 / scenario.camera.rate_hz
        self.states: dict[str, int] = {}
        self.operator = SimulatedOperator()

    def run(self, vehicle: Vehicle) -> None:
        cfg = self.scenario.follower_config()
        models = build_models(cfg)  # before take-off: a bad checkpoint fails on the ground
        follower = Follower(vehicle, perception=None, servo=cfg.servo,
                            altitude_m=self.scenario.vehicle.altitude_m)
        follower.start()
        self._advance_until(follower, FollowerState.ACQUIRE, TAKEOFF_TIMEOUT_S, "take off")
        reference = self.world.render(segmentation=False)
        follower.perception = build_pipeline(
            cfg, reference.frame.image, self._resolve_queries(cfg.perception.queries),
            base_dir=self.scenario.source.parent if self.scenario.source else None,
            models=models)
        if self.recorder is not None:
            self.recorder.log_intrinsics(reference.frame.intrinsics)
        self.follow_started_s = self.world.time
        self._follow(follower, self.follow_started_s + self.scenario.scenario.duration_s)
        self.follow_ended_s = self.world.time
        if self.options.land:
            follower.finish()
            self._advance_until(follower, FollowerState.DONE, LANDING_TIMEOUT_S, "land")

    def _advance_until(self, follower: Follower, state: FollowerState, timeout_s: float,
                       what: str) -> None:
        deadline = self.world.time + timeout_s
        while follower.poll() is not state:
            if follower.state is FollowerState.FAILSAFE:
                raise RunError(f"the vehicle went into failsafe while trying to {what}")
            if self.world.time > deadline:
                raise RunError(f"the vehicle did not {what} within {timeout_s:.0f} s of "
                               f"simulated time (follower state {follower.state.value}, "
                               f"vehicle mode {follower.vehicle.state().mode.value})")
            self.world.step_until(self.world.time + self.frame_period)

    def _resolve_queries(self, queries: tuple[QuerySpec, ...]) -> tuple[QuerySpec, ...]:
        """The simulated user clicks on (or boxes) the named objects in the reference frame."""
        resolved = []
        for q in queries:
            if q.on is None:
                resolved.append(q)
                continue
            if q.kind == "box":
                box = self.world.project_box(q.on)
                where = {"box": tuple(float(x) for x in box)} if box is not None else None
            else:
                uv = self.world.project(q.on)
                where = {"pixel": (float(uv[0]), float(uv[1]))} if uv is not None else None
            if where is None:
                raise RunError(
                    f"query {q.label!r}: {q.on!r} is not in the camera's view at the reference "
                    f"frame (t = {self.world.time:.2f} s); move the vehicle's start or the "
                    f"object, or give the query as a pixel")
            resolved.append(q.model_copy(update={"on": None, **where}))
        return tuple(resolved)

    def _follow(self, follower: Follower, end_s: float) -> None:
        start, name = self.world.time, self.scenario.target_name
        total = round(end_s - start, 1)
        bar = tqdm(total=total, unit="sim s", disable=not self.options.progress,
                   desc=self.scenario.scenario.name, leave=False)
        with bar:
            while self.world.next_frame_time() < end_s - 1e-9:
                sim = self.world.advance_frame(segmentation=True)
                step = follower.on_frame(sim.frame)
                truth = sim.truth_of(name)
                self._record(sim, truth, step)
                self.operator.observe(follower.perception, truth, sim.frame.timestamp)
                if follower.state is FollowerState.FAILSAFE:
                    raise RunError("the vehicle went into failsafe while following")
                bar.n = min(round(self.world.time - start, 1), total)
                bar.set_postfix_str(step.state.value, refresh=sim.frame.index % 15 == 0)

    def _record(self, sim: SimFrame, truth: TargetTruth, step: FollowerStep) -> None:
        name = truth.name
        truth_mask = sim.mask(name)
        target = step.perception.target if step.perception is not None else None
        predicted = target.masks[0] if target is not None and len(target) else None
        vehicle = self.world.vehicle_pose()
        score = self.metrics.add(sim.frame.timestamp, vehicle.position, truth.pose.position,
                                 truth_mask, truth.occluded, predicted)
        self.states[step.state.value] = self.states.get(step.state.value, 0) + 1
        if self.recorder is None:
            return
        error = step.error
        command = step.command
        scalars = {
            "tracking_error_m": float(np.linalg.norm(vehicle.position[:2]
                                                     - truth.pose.position[:2])),
            "servo_error_m": float(np.linalg.norm(error)) if error is not None else np.nan,
            "command/vx": float(command.velocity[0]) if command else np.nan,
            "command/vy": float(command.velocity[1]) if command else np.nan,
            "command/vz": float(command.velocity[2]) if command else np.nan,
            "mask_iou": score.iou if score.reported else np.nan,
            "confidence": float(target.scores[0])
            if target is not None and predicted is not None else np.nan,
            "target_occluded": float(truth.occluded),
        }
        self.recorder.log_step(
            sim.frame, vehicle.position, {name: truth.pose.position}, step.state.value,
            scalars, target=target, ground_truth_mask=truth_mask)

    def summary(self, wall_time_s: float, completed: bool) -> dict[str, Any]:
        sc = self.scenario
        start = self.follow_started_s
        end = self.follow_ended_s if self.follow_ended_s is not None else self.world.time
        followed = end - start if start is not None else 0.0
        head: dict[str, Any] = {
            "scenario": sc.scenario.name,
            "seed": sc.scenario.seed,
            "controller": sc.servo.kind,
            "descriptor": sc.perception.descriptor,
            "detector": sc.perception.detector,
            "vehicle": self.options.vehicle,
            "completed": completed,
            "sim_duration_s": round(self.world.time, 4),
            "follow_duration_s": round(followed, 4),
            "wall_time_s": round(wall_time_s, 3),
            "real_time_factor": round(self.world.time / wall_time_s, 3) if wall_time_s else 0.0,
            "follower_states": self.states,
            "operator_clicks": self.operator.clicks,
        }
        if self.metrics.times:
            head.update(self.metrics.summary())
        return head


def format_summary(summary: dict[str, Any]) -> str:
    """A small table for the terminal."""
    rows = [(k, v) for k, v in summary.items() if not isinstance(v, (dict, list))]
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
