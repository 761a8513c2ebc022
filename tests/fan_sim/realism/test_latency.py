"""Perception latency in simulated time: the latest-frame reader's choice of frames, the
latency models, and commands held for exactly the latency."""

from __future__ import annotations

import numpy as np
import pytest

from fan_core.types import FlightMode, VehicleState, VelocityCommand
from fan_sim.realism.config import LatencySection
from fan_sim.realism.latency import DelayedCommands, PerceptionLatency, PerceptionTimer
from fan_sim.realism.link import FrameArrivals, GilbertElliott
from fan_sim.realism.profiles import BACKENDS, TRACKERS
from fan_sim.realism.timeline import Timeline

from .conftest import FakeWorld, RecordingVehicle

PERIOD = 1.0 / 30.0


def reference_reader(arrivals: list[tuple[int, float]], latencies: list[float],
                     start: float) -> tuple[list[tuple[int, float]], int]:
    """LatestFrameReader's buffer of one, written from the reader's side: each arrival
    overwrites the buffer (an unread frame overwritten is dropped); perception, when free,
    takes the buffer if it holds a new frame, else waits for the next arrival.
    Returns the (frame, start) taken and the number dropped."""
    taken: list[tuple[int, float]] = []
    buffer: int | None = None
    dropped, i, free = 0, 0, start
    for latency in latencies:
        while i < len(arrivals) and arrivals[i][1] <= free + 1e-9:
            if buffer is not None:
                dropped += 1
            buffer = arrivals[i][0]
            i += 1
        if buffer is None:  # nothing new: wait for the next frame to arrive
            if i >= len(arrivals):
                break
            buffer, free = arrivals[i]
            i += 1
        taken.append((buffer, free))
        buffer = None
        free += latency
    return taken, dropped


@pytest.mark.parametrize("ratio,processed,replaced", [
    (0.0, 1.0, 0.0), (0.5, 1.0, 0.0), (1.0, 1.0, 0.0), (1.5, 2 / 3, 1 / 3),
    (2.0, 1 / 2, 1 / 2), (3.0, 1 / 3, 2 / 3), (4.5, 2 / 9, 7 / 9)])
def test_frames_taken_and_replaced_for_a_fixed_latency(ratio: float, processed: float,
                                                       replaced: float) -> None:
    """Latency L = ratio x frame period: perception takes the newest arrived frame when
    it is free; of 900 frames, `processed` and `replaced` are the exact shares."""
    arrivals = FrameArrivals(PERIOD)
    taken, after, free, n_replaced = [], -1, 0.0, 0
    while True:
        k, start, skipped = arrivals.choose(after, free)
        if k >= 900:
            break
        taken.append(k)
        n_replaced += len(skipped)
        after, free = k, start + ratio * PERIOD
    span = taken[-1] + 1  # frames up to the last taken
    assert len(taken) / span == pytest.approx(processed, abs=2 / span)
    assert n_replaced / span == pytest.approx(replaced, abs=2 / span)
    assert len(taken) + n_replaced == span  # every frame is taken or replaced


@pytest.mark.parametrize("seed", range(4))
def test_choices_match_a_latest_frame_reader(seed: int) -> None:
    """Random latencies, a transport delay and a lossy link: the frames taken, when, and
    how many are replaced unseen are those of a buffer of one seen from the reader."""
    rng = np.random.default_rng(seed)
    transport = float(rng.uniform(0.0, 0.2))
    channel = GilbertElliott.from_rate(0.1, 3.0, np.random.default_rng(seed + 10))
    arrivals = FrameArrivals(PERIOD, transport, channel)
    latencies = list(rng.uniform(0.0, 0.3, size=200))
    k_first = arrivals.first_tick(0.0)
    arrived = [(k, arrivals.arrival(k)) for k in range(k_first, 3000) if not arrivals.lost(k)]
    expected, dropped = reference_reader(arrived, latencies, start=0.0)
    taken, after, free, replaced = [], k_first - 1, 0.0, 0
    for latency in latencies:
        k, start, skipped = arrivals.choose(after, free)
        taken.append((k, start))
        replaced += len(skipped)
        after, free = k, start + latency
    assert [k for k, _ in taken] == [k for k, _ in expected]
    assert np.allclose([s for _, s in taken], [s for _, s in expected], atol=1e-9)
    assert replaced == dropped


def test_backend_latencies_are_the_papers() -> None:
    dino, sam = BACKENDS["dino_solo"], BACKENDS["sam_dino"]
    assert dino.latency_s(320, 240) == pytest.approx(1 / 15.67)
    assert dino.latency_s(640, 480) == pytest.approx(1 / 14.37)
    assert sam.latency_s(320, 240) == pytest.approx(1 / 0.601)  # 1.66 s
    assert sam.latency_s(1920, 1080) == pytest.approx(1 / 0.536)  # the larger size's
    mid = dino.latency_s(480, 400)  # 192000 px: 1/2 of the way between the two sizes
    assert mid == pytest.approx(1 / (15.67 + 0.5 * (14.37 - 15.67)))


@pytest.mark.parametrize("value,detector,expected", [
    (0.15, "pixel", 0.15), ("dino_solo", "mask", 1 / 15.67), ("auto", "pixel", 1 / 15.67),
    ("auto", "mask", 1 / 0.601), ("auto", "kmeans", 1 / 0.03)])
def test_latency_from_the_config(value: float | str, detector: str, expected: float) -> None:
    cfg = LatencySection(perception=value)
    latency = PerceptionLatency.from_config(cfg, detector, 320, 240, np.random.default_rng(0))
    assert [latency.draw() for _ in range(3)] == pytest.approx([expected] * 3)


def test_jittered_latency_has_its_mean_and_spread() -> None:
    cfg = LatencySection(perception=0.1, jitter_s=0.02)
    latency = PerceptionLatency.from_config(cfg, "pixel", 320, 240, np.random.default_rng(3))
    draws = np.array([latency.draw() for _ in range(20000)])
    assert draws.mean() == pytest.approx(0.1, rel=0.01)
    assert draws.std() == pytest.approx(0.02, rel=0.03)
    assert draws.min() > 0.0
    again = PerceptionLatency.from_config(cfg, "pixel", 320, 240, np.random.default_rng(3))
    assert [again.draw() for _ in range(5)] == list(draws[:5])  # seeded


def test_measured_latency_scales_the_wall_time() -> None:
    wall = iter([10.0, 10.25])
    timer = PerceptionTimer(PerceptionLatency(None, factor=4.0), wall=lambda: next(wall))
    timer.start(2.0, None)
    assert timer.busy_until() == pytest.approx(2.0 + 4.0 * 0.25)
    assert timer.busy_until() == pytest.approx(3.0)  # measured once


def test_tracker_latencies_are_the_papers_stages_in_turn() -> None:
    """DeAOT (28.74 / 17.13 FPS) or SiamMask (50.3 / 49.2) after the DINO features (17.46
    traced at 320x240, 11.55 at 640x480): the paper's 6-20 FPS of tracking."""
    deaot, siam = TRACKERS["deaot_dino"], TRACKERS["siammask_dino"]
    assert deaot.latency_s(320, 240) == pytest.approx(1 / 28.74 + 1 / 17.46)  # 92 ms
    assert deaot.latency_s(640, 480) == pytest.approx(1 / 17.13 + 1 / 11.55)
    assert siam.latency_s(320, 240) == pytest.approx(1 / 50.3 + 1 / 17.46)  # 77 ms


@pytest.mark.parametrize("detector_ran,expected", [(True, 1 / 0.601),
                                                   (False, 1 / 28.74 + 1 / 17.46)])
def test_a_staged_latency_charges_what_ran(detector_ran: bool, expected: float) -> None:
    """Staged: a frame the detector ran on takes the detection pipeline's latency, one the
    tracker alone handled the tracker's; known only once the frame is processed."""
    cfg = LatencySection(perception="sam_dino", tracking="deaot_dino")
    latency = PerceptionLatency.from_config(cfg, "pixel", 320, 240, np.random.default_rng(0))
    assert latency.staged and not latency.known_in_advance
    with pytest.raises(ValueError, match="staged"):
        latency.draw()
    timer = PerceptionTimer(latency)
    timer.detector_ran = lambda: detector_ran
    timer.start(5.0, None)
    assert timer.busy_until() == pytest.approx(5.0 + expected)
    assert timer.detector_frames == int(detector_ran)
    timer.detector_ran = lambda: not detector_ran
    assert timer.busy_until() == pytest.approx(5.0 + expected)  # decided once a frame


@pytest.mark.parametrize("fields,message", [
    ({"perception": "measured", "tracking": 0.05}, "unset tracking"),
    ({"perception": 1.0, "tracking": "deaot"}, "'deaot_dino', 'siammask_dino'"),
    ({"perception": 1.0, "tracking": -0.1}, "within 0..10"),
])
def test_bad_staged_latencies_are_refused(fields: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        LatencySection(**fields)


def _hovering(world: FakeWorld) -> RecordingVehicle:
    state = VehicleState(0.0, np.array([0.0, 0.0, 4.0]), np.zeros(3),
                         np.array([1.0, 0.0, 0.0, 0.0]), FlightMode.HOLD)
    return RecordingVehicle(world, state)


@pytest.mark.parametrize("latency", [0.0, 0.05, 0.1, 0.4, 1.7])
def test_commands_are_applied_exactly_the_latency_later(latency: float) -> None:
    """A command sent for a frame taken at t reaches the vehicle at t + L (the world's
    last physics step not after it), while time is stepped in frame periods."""
    world = FakeWorld()
    timeline = Timeline(world)  # type: ignore[arg-type]
    inner = _hovering(world)
    timer = PerceptionTimer(PerceptionLatency(latency))
    vehicle = DelayedCommands(inner, timeline, timer)
    arrivals = FrameArrivals(PERIOD)
    after, free, sent = -1, 0.0, []
    for _ in range(60):
        k, start, _ = arrivals.choose(after, free)
        timeline.advance(start)
        timer.start(start, latency)
        vehicle.send_velocity(VelocityCommand(start, np.array([1.0, 0.0, 0.0])))
        sent.append(start)
        after, free = k, timer.busy_until()
    timeline.advance(sent[-1] + latency + 0.01)
    arrived = [t for t, _ in inner.commands]
    assert len(arrived) == len(sent) == vehicle.delivered
    for t_sent, t_arrived, (_, cmd) in zip(sent, arrived, inner.commands, strict=True):
        assert cmd.timestamp == t_sent
        assert t_sent + latency - world.physics_dt < t_arrived <= t_sent + latency + 1e-9


def test_landing_drops_a_command_on_its_way() -> None:
    world = FakeWorld()
    timeline = Timeline(world)  # type: ignore[arg-type]
    inner = _hovering(world)
    timer = PerceptionTimer(PerceptionLatency(0.5))
    vehicle = DelayedCommands(inner, timeline, timer)
    timer.start(0.0, 0.5)
    vehicle.send_velocity(VelocityCommand(0.0, np.array([1.0, 0.0, 0.0])))
    timeline.advance(0.2)
    vehicle.land()
    timeline.advance(2.0)
    assert inner.commands == [] and inner.requests == [(0.2, "land")]


def test_timeline_fires_events_in_time_order_at_their_times() -> None:
    world = FakeWorld()
    timeline = Timeline(world)  # type: ignore[arg-type]
    fired: list[tuple[str, float]] = []
    for name, t in [("c", 0.3), ("a", 0.1), ("b", 0.2), ("a2", 0.1)]:
        timeline.schedule(t, lambda n=name: fired.append((n, world.time)))
    timeline.schedule(0.15, lambda: fired.append(("never", world.time))).cancel()
    timeline.advance(0.25)
    assert [n for n, _ in fired] == ["a", "a2", "b"]
    assert [t for _, t in fired] == pytest.approx([0.1, 0.1, 0.2])
    assert world.time == pytest.approx(0.248) and timeline.pending == 1
