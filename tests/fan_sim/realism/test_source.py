"""The realism frame source and rig against the real world: frames rendered at their
capture times, handed over when perception is free, commands applied a latency later,
and with every model off exactly the plain source's run."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fan_core.types import VehicleState, VelocityCommand
from fan_core.vehicle.base import Vehicle
from fan_sim import runner
from fan_sim.realism.config import RealismSection
from fan_sim.realism.latency import DelayedCommands, PerceptionLatency, PerceptionTimer
from fan_sim.realism.link import FrameArrivals
from fan_sim.realism.rig import Rig, build_rig
from fan_sim.realism.source import RealismFrameSource
from fan_sim.realism.timeline import Timeline, TimelineClock
from fan_sim.scenario import Scenario, load_scenario
from fan_sim.world import World


class Forwarding(Vehicle):
    """Passes everything to the world's vehicle and notes when commands arrive."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.arrivals: list[tuple[float, float]] = []  # (world time, command timestamp)

    def state(self) -> VehicleState:
        return self.world.vehicle.state()

    def takeoff(self, altitude_m: float) -> None:
        self.world.vehicle.takeoff(altitude_m)

    def send_velocity(self, command: VelocityCommand) -> None:
        self.arrivals.append((self.world.time, command.timestamp))
        self.world.vehicle.send_velocity(command)

    def hold(self) -> None:
        self.world.vehicle.hold()

    def land(self) -> None:
        self.world.vehicle.land()


@pytest.fixture(scope="module")
def shared_world() -> Iterator[World]:
    world = World(load_scenario("rc_car"))
    yield world
    world.close()


MakeRig = Callable[[dict[str, Any]], tuple[World, "Forwarding", Rig]]


@pytest.fixture
def rig(shared_world: World) -> MakeRig:
    """A rig with these [realism] settings around the world, reset and hovering at 4 m."""
    def make(realism: dict[str, Any]) -> tuple[World, Forwarding, Rig]:
        return _rig(shared_world, realism)
    return make


def _rig(world: World, realism: dict[str, Any]) -> tuple[World, Forwarding, Rig]:
    sc = world.scenario.model_copy(
        update={"realism": RealismSection.model_validate(realism)})
    world.reset()
    world.place_vehicle((1.5, 0.3, 4.0), yaw=math.pi / 2)
    inner = Forwarding(world)
    return world, inner, build_rig(sc, world, inner)


def _fly(world: World, rig: Rig, seconds: float, ready: list[float] | None = None
         ) -> list[tuple[float, float]]:
    """Frames until `seconds`, a command for each: (frame timestamp, handed-over time).
    `ready`: the command is sent once the source says the result exists (as the
    follower does), and the world's time then is noted there."""
    rig.source.reference_frame()
    out = []
    while (frame := rig.source.next_frame(until=seconds)) is not None:
        out.append((frame.timestamp, world.time))
        if ready is not None:
            rig.source.result_ready(frame)
            ready.append(world.time)
        rig.vehicle.send_velocity(VelocityCommand(frame.timestamp, np.array([0.2, 0.0, 0.0])))
    return out


@pytest.mark.parametrize("latency,transport", [(0.1, 0.0), (0.05, 0.1), (0.3, 0.25)])
def test_frames_commands_and_times(rig: MakeRig, latency: float, transport: float) -> None:
    world, inner, made = rig({"latency": {"perception": latency},
                              "camera": {"transport_latency_s": transport}})
    frames = _fly(world, made, 2.0)
    dt, period = world.physics_dt, world.frame_period
    stamps = np.array([t for t, _ in frames])
    handed = np.array([h for _, h in frames])
    # Rendered at camera ticks; handed over once arrived and perception is free.
    ticks = stamps / period
    assert np.abs(ticks - np.round(ticks)).max() * period < dt + 1e-9
    assert (handed - stamps >= transport - dt - 1e-9).all()
    assert (np.diff(handed) >= latency - dt - 1e-9).all()
    # Perception is never idle while a frame waits: starts are latency apart or a
    # frame's arrival.
    arrival = stamps + transport
    for previous, start, arrived in zip(handed[:-1], handed[1:], arrival[1:], strict=True):
        assert start == pytest.approx(max(previous + latency, arrived), abs=dt + 1e-9)
    # The command for a frame reaches the vehicle exactly the latency after perception
    # started on it (the world stands on the physics step before each of those times).
    starts = dict(zip(stamps, handed, strict=True))
    arrivals = [(t, stamp) for t, stamp in inner.arrivals if starts[stamp] + latency < 2.0]
    assert len(arrivals) >= len(frames) - 2
    for t, stamp in arrivals:
        assert t == pytest.approx(starts[stamp] + latency, abs=dt + 1e-9)


@pytest.mark.parametrize("latency,transport", [(0.1, 0.0), (0.05, 0.1), (0.3, 0.25)])
def test_time_goes_on_to_the_result(rig: MakeRig, latency: float, transport: float) -> None:
    """`result_ready`: the world stands at the frame's start plus its latency (a result
    due after the run's end: at the end), and the command sent then arrives then; the
    frames taken and their times are those of the run that leaves the command to wait
    (commands cannot change which frame is next)."""
    realism = {"latency": {"perception": latency}, "camera": {"transport_latency_s": transport}}
    world, _, made = rig(realism)
    waited = _fly(world, made, 2.0)
    world, inner, made = rig(realism)
    ready: list[float] = []
    frames = _fly(world, made, 2.0, ready)
    assert frames == waited
    dt = world.physics_dt
    for (_, start), at in zip(frames, ready, strict=True):
        assert at == pytest.approx(min(start + latency, 2.0), abs=dt + 1e-9)
    # Sent then, on the physics step before the result's time: the command passes at
    # that step (the last one's after the run, when time would pass it).
    at_ready = {stamp: at for (stamp, _), at in zip(frames, ready, strict=True)}
    sent = {stamp: t for t, stamp in inner.arrivals}
    assert len(sent) >= len(frames) - 1
    assert all(t == at_ready[stamp] for stamp, t in sent.items())
    counts = made.summary() if made.summary else {}
    assert counts["frames_rendered"] - counts["frames_processed"] - 1 <= 5


def test_time_goes_on_to_a_measured_result(rig: MakeRig) -> None:
    """A latency known only once the frame is processed (measured here; staged alike):
    the next take is known then, and only it and the frames in transit after it are
    rendered as time passes them to the result."""
    world, _, _ = rig({})
    wall = itertools.count(0.0, 0.025)  # 25 ms per look, x 4: 100 ms a frame
    timer = PerceptionTimer(PerceptionLatency(None, factor=4.0), wall=lambda: next(wall))
    timeline = Timeline(world)
    source = RealismFrameSource(world, timeline, timer, FrameArrivals(world.frame_period, 0.05))
    vehicle = DelayedCommands(world.vehicle, timeline, timer)
    ready: list[float] = []
    frames = _fly(world, Rig(vehicle, source, TimelineClock(timeline)), 2.0, ready)
    dt = world.physics_dt
    for (_, start), at in zip(frames, ready, strict=True):
        assert at == pytest.approx(min(start + 0.1, 2.0), abs=dt + 1e-9)
    starts = np.array([h for _, h in frames])
    assert np.diff(starts) == pytest.approx(0.1, abs=dt + 1e-9)
    # Frames in transit at a result (50 ms: at most 2) and the reference frame.
    assert source.rendered <= 3 * source.processed + 1


def test_transport_latency_renders_only_the_frames_taken(rig: MakeRig) -> None:
    """A latency known in advance: the frames in transit that perception takes next are
    rendered as time passes them, no others. `measured`: all frames in transit are."""
    world, _, made = rig({"latency": {"perception": 0.05},
                          "camera": {"transport_latency_s": 0.2}})
    _fly(world, made, 2.0)
    counts = made.summary() if made.summary else {}
    # Besides the reference frame and the frames taken: those still in transit at the
    # end, taken after it (takes are >= 0.05 s apart: at most 0.2 / 0.05 + 1 of them).
    extra = counts["frames_rendered"] - counts["frames_processed"] - 1
    assert 0 <= extra <= 5
    # Measured on a wall clock that runs 25 ms per look, x 2: 50 ms a frame.
    world, _, _ = rig({})
    wall = itertools.count(0.0, 0.025)
    timer = PerceptionTimer(PerceptionLatency(None, factor=2.0), wall=lambda: next(wall))
    timeline = Timeline(world)
    source = RealismFrameSource(world, timeline, timer, FrameArrivals(world.frame_period, 0.2))
    vehicle = DelayedCommands(world.vehicle, timeline, timer)
    measured = _fly(world, Rig(vehicle, source, TimelineClock(timeline)), 2.0)
    ages = np.array([h - t for t, h in measured])  # arrived 0.2 s late, waited < a period
    assert (ages > 0.2 - world.physics_dt).all()
    assert (ages < 0.2 + world.frame_period + world.physics_dt).all()
    assert source.processed == len(measured) and source.rendered > source.processed + 15


def test_every_frame_is_taken_lost_or_replaced(rig: MakeRig) -> None:
    world, _, made = rig({"latency": {"perception": 0.11},
                          "camera": {"drop_rate": 0.1, "drop_burst_frames": 3.0}})
    frames = _fly(world, made, 6.0)
    c = made.summary() if made.summary else {}
    # From the reference frame's tick (0) to the last frame taken.
    last = round(frames[-1][0] / world.frame_period)
    assert c["frames_processed"] + c["frames_lost"] + c["frames_replaced"] == last + 1
    assert c["frames_processed"] == len(frames)
    assert 0.03 < c["frames_lost"] / (last + 1) < 0.2


def _summary(tmp_path: Path, scenario: Scenario, name: str) -> dict[str, Any]:
    options = runner.RunOptions(duration_s=3.0, progress=False, record=False, land=False)
    return runner.run_scenario(scenario, tmp_path / name, options).summary


def test_with_every_model_off_the_realism_path_is_the_plain_run(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Zero latency, no faults, true pose, through the realism machinery anyway: every
    metric is the plain run's, to the last bit."""
    sc = load_scenario("rc_car")
    plain = _summary(tmp_path, sc, "plain")
    monkeypatch.setattr(runner, "build_rig", partial(build_rig, force=True))
    forced = _summary(tmp_path, sc, "forced")
    assert forced["realism"]["frames_processed"] == plain["frames"] == 90
    drop = {"wall_time_s", "real_time_factor", "realism"}
    assert {k: v for k, v in forced.items() if k not in drop} == \
        {k: v for k, v in plain.items() if k not in drop}
    assert "realism" not in plain  # the ideal summary is today's


def test_the_rig_composes_what_is_on(shared_world: World) -> None:
    from fan_sim.frame_source import SimClock, SimFrameSource
    from fan_sim.realism.estimator import EstimatedPose

    sc = shared_world.scenario
    vehicle = shared_world.vehicle
    plain = build_rig(sc, shared_world, vehicle)
    assert plain.vehicle is vehicle and plain.summary is None
    assert type(plain.source) is SimFrameSource and type(plain.clock) is SimClock
    realistic = sc.model_copy(update={"realism": RealismSection(profile="paper_dino")})
    rig = build_rig(realistic, shared_world, vehicle)
    assert isinstance(rig.vehicle, DelayedCommands)
    assert isinstance(rig.vehicle.inner, EstimatedPose) and rig.vehicle.inner.inner is vehicle
    # Under PX4 the follower reads EKF2's estimate: no estimator of ours on top.
    px4 = build_rig(realistic, shared_world, vehicle, px4=True)
    assert isinstance(px4.vehicle, DelayedCommands) and px4.vehicle.inner is vehicle
    assert px4.summary is not None and px4.summary()["pose"] == "estimated (EKF2)"


def test_a_result_due_after_the_run_is_not_waited_for(tmp_path: Path) -> None:
    """A 10 s latency in a 2 s run (a fuzzed scenario at the bound): the first result is
    due 8 s after the end; the run ends at its duration instead of waiting for it
    (it followed for 10.05 s)."""
    sc = load_scenario("twin_crossing")
    sc = sc.model_copy(update={"realism": RealismSection.model_validate(
        {"latency": {"tracking": 10.0}})})
    result = runner.run_scenario(sc, tmp_path, runner.RunOptions(
        duration_s=2.0, record=False, progress=False, land=False))
    assert result.completed
    assert 2.0 - 1.0 / sc.camera.rate_hz <= result.summary["follow_duration_s"] <= 2.0 + 1e-6
