"""The mission loop (fan_core.mission) on a kinematic vehicle, a clock that steps it and
a synthetic downward camera that draws a red square where a world target projects: the
whole take-off / reference / follow / land sequence without a simulator."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from fan_core.config import FollowerConfig, PerceptionConfig, QuerySpec, ServoConfig
from fan_core.control.servo import CameraMount
from fan_core.follower import FollowerStep
from fan_core.mission import (
    STALL_LIMIT,
    Mission,
    MissionError,
    MissionObserver,
    MissionOptions,
    MissionPhase,
)
from fan_core.perception.pipeline import TargetPipeline
from fan_core.preflight import PreflightError
from fan_core.types import CameraIntrinsics, FlightMode, Frame
from fan_core.vehicle.kinematic import KinematicVehicle

K = CameraIntrinsics.from_fovy(60.0, 160, 120)
ALTITUDE = 1.0
RATE_HZ = 30.0
GREEN, RED = (60, 140, 60), (220, 30, 30)
TARGET = (0.25, -0.15)  # world xy of the red square; the vehicle takes off at the origin
# Where it is seen from the take-off altitude (yaw 0 = east, image top = east): right of
# the centre (south) and above it (east).
TARGET_PX = (80.0 + 0.15 * K.fx / ALTITUDE, 60.0 - 0.25 * K.fy / ALTITUDE)


class KinematicClock:
    """Time is the vehicle's; waiting steps it."""

    def __init__(self, vehicle: KinematicVehicle, dt: float = 0.01) -> None:
        self.vehicle, self.dt = vehicle, dt

    def now(self) -> float:
        return self.vehicle.time

    def wait_until(self, t: float) -> None:
        while self.vehicle.time < t - 1e-9:
            self.vehicle.step(min(self.dt, t - self.vehicle.time))


class StuckClock(KinematicClock):
    waits = 0

    def wait_until(self, t: float) -> None:
        self.waits += 1


class SquareCamera:
    """A downward camera over green ground with a red square target at `target` (world)."""

    def __init__(self, vehicle: KinematicVehicle, clock: KinematicClock,
                 target: tuple[float, float] = TARGET) -> None:
        self.vehicle, self.clock = vehicle, clock
        self.target = np.array([*target, 0.0])
        self.mount = CameraMount.downward()
        self.index = 0
        self.intrinsics = K

    def _render(self) -> Frame:
        vs = self.vehicle.state()
        pose = self.mount.camera_pose(vs.position, vs.quaternion)
        image = np.full((K.height, K.width, 3), GREEN, np.uint8)
        p = pose.rotation().T @ (self.target - pose.position)
        if p[2] > 0:
            u, v = K.project(p[None])[0]
            cv2.rectangle(image, (int(u) - 6, int(v) - 6), (int(u) + 6, int(v) + 6), RED, -1)
        self.index += 1
        return Frame(image, self.clock.now(), K, None, self.index)

    def reference_frame(self) -> Frame:
        return self._render()

    def next_frame(self, until: float) -> Frame | None:
        t = (np.floor(self.clock.now() * RATE_HZ + 1e-6) + 1) / RATE_HZ
        if t >= until - 1e-9:
            return None
        self.clock.wait_until(t)
        return self._render()

    def result_ready(self, frame: Frame) -> None:
        """Perception takes no time on this clock."""


class Log(MissionObserver):
    def __init__(self) -> None:
        self.phases: list[MissionPhase] = []
        self.references: list[Frame] = []
        self.steps: list[FollowerStep] = []

    def on_phase(self, phase: MissionPhase, t: float) -> None:
        self.phases.append(phase)

    def on_reference(self, frame: Frame, perception: TargetPipeline) -> None:
        self.references.append(frame)

    def on_step(self, frame: Frame, step: FollowerStep) -> None:
        self.steps.append(step)


def _config(*queries: QuerySpec) -> FollowerConfig:
    queries = queries or (
        QuerySpec(label="target", kind="click", pixel=TARGET_PX),
        QuerySpec(label="ground", kind="click", pixel=(10.0, 110.0)))
    return FollowerConfig(perception=PerceptionConfig(target_label="target", queries=queries,
                                                      min_area_px=20),
                          servo=ServoConfig(kp=1.5, max_speed_mps=1.0))


def _mission(duration_s: float = 2.0, clock_cls: type[KinematicClock] = KinematicClock,
             config: FollowerConfig | None = None, **options: object
             ) -> tuple[Mission, KinematicVehicle, Log]:
    vehicle = KinematicVehicle(climb_gain=4.0, land_speed_mps=2.0)
    clock = clock_cls(vehicle)
    log = Log()
    opts = MissionOptions(altitude_m=ALTITUDE, duration_s=duration_s, takeoff_timeout_s=5.0,
                          landing_timeout_s=5.0, poll_interval_s=1 / RATE_HZ,
                          **options)  # type: ignore[arg-type]
    mission = Mission(vehicle, SquareCamera(vehicle, clock), clock, config or _config(), opts,
                      observers=[log])
    return mission, vehicle, log


def test_mission_takes_off_follows_the_target_and_lands() -> None:
    mission, vehicle, log = _mission(duration_s=3.0)
    report = mission.run()
    assert report.completed and report.stopped is None
    assert log.phases == [MissionPhase.PREFLIGHT, MissionPhase.TAKEOFF, MissionPhase.FOLLOW,
                          MissionPhase.LANDING, MissionPhase.DONE]
    assert len(log.references) == 1
    assert report.frames == len(log.steps) == pytest.approx(3.0 * RATE_HZ, abs=1)
    assert report.tracked_frames >= 0.9 * report.frames
    # It flew over the target (0.29 m away at take-off): within 3 cm after 3 s.
    assert report.follow_ended_s - report.follow_started_s == pytest.approx(3.0, abs=0.05)
    assert np.hypot(*(vehicle.position[:2] - TARGET)) < 0.03
    assert vehicle.mode is FlightMode.LANDED


@pytest.mark.parametrize("land_on_abort", [True, False])
def test_a_stop_ends_following_at_the_next_frame(land_on_abort: bool) -> None:
    mission, vehicle, log = _mission(land_on_abort=land_on_abort)

    class StopAtTen(MissionObserver):
        def on_step(self, frame: Frame, step: FollowerStep) -> None:
            if len(log.steps) == 10:
                mission.stop("SIGINT")

    mission.observers.append(StopAtTen())
    report = mission.run()
    assert report.stopped == "SIGINT" and not report.completed
    assert report.frames == 10
    # Hardware lands after a stop; the simulator just ends.
    assert (vehicle.mode is FlightMode.LANDED) is land_on_abort
    assert (MissionPhase.LANDING in log.phases) is land_on_abort
    assert log.phases[-1] is MissionPhase.DONE


def test_a_stop_before_take_off_never_arms() -> None:
    mission, vehicle, log = _mission()
    mission.stop("SIGTERM")
    report = mission.run()
    assert report.stopped == "SIGTERM" and report.frames == 0
    assert vehicle.mode is FlightMode.DISARMED and vehicle.position[2] == 0.0


def test_failsafe_ends_the_mission_without_commanding() -> None:
    mission, vehicle, log = _mission()

    class Failsafe(MissionObserver):
        def on_step(self, frame: Frame, step: FollowerStep) -> None:
            if len(log.steps) == 5:
                vehicle.mode = FlightMode.FAILSAFE

    mission.observers.append(Failsafe())
    with pytest.raises(MissionError, match="failsafe while following"):
        mission.run()
    assert mission.report.frames == 6  # the frame that saw the failsafe is the last
    assert vehicle.mode is FlightMode.FAILSAFE  # no land request over the autopilot's


def test_take_off_timeout_is_an_error() -> None:
    mission, vehicle, _ = _mission(land_on_abort=False)
    vehicle.climb_gain = 0.0  # never climbs
    with pytest.raises(MissionError, match="did not take off within 5 s"):
        mission.run()
    assert 5.0 < vehicle.time <= 5.0 + 2.5 / RATE_HZ  # at the first poll past the deadline


def test_a_clock_that_does_not_advance_stops_the_mission() -> None:
    """A simulation whose time is stuck (MuJoCo resetting unstable physics) would wait
    for the take-off forever."""
    mission, vehicle, _ = _mission(clock_cls=StuckClock)
    with pytest.raises(MissionError, match="time stopped advancing at t = 0.000 s") as err:
        mission.run()
    assert isinstance(mission.clock, StuckClock) and mission.clock.waits == STALL_LIMIT + 1
    # It tried to land (land_on_abort), which the stuck clock defeats too: said in a note.
    assert any("then landing failed too" in n for n in err.value.__notes__)


def test_the_wall_clock_watchdog_stops_a_slow_mission() -> None:
    wall = iter(np.arange(0.0, 1e4, 0.25))  # a quarter of a wall second per look
    mission, vehicle, _ = _mission(duration_s=60.0, wall_limit_s=10.0)
    mission._wall = lambda: float(next(wall))
    with pytest.raises(MissionError, match="wall-clock watchdog of 10 s"):
        mission.run()
    assert vehicle.mode is FlightMode.LANDED  # land_on_abort: an error while airborne lands


def _write(path: Path, image: np.ndarray) -> Path:
    cv2.imwrite(str(path), image)
    return path


@pytest.mark.parametrize("case,match", [
    ("missing image", "example image .* does not exist"),
    ("empty image file", "is an empty file"),
    ("corrupt image", "not an image OpenCV can read"),
    ("empty mask", "mask .* is empty"),
    ("mask of another size", "is 8x8 but the example image is 16x16"),
    ("pixel outside", r"pixel \[170.0, 20.0\] lies outside the 160x120"),
    ("box outside", "reaches outside the 160x120"),
    ("inverted box", "x0 < x1 and y0 < y1"),
    ("simulated click", "simulated object 'car'"),
    ("text without a text encoder", "has no text encoder"),
])
def test_bad_inputs_are_refused_on_the_ground(tmp_path: Path, case: str, match: str) -> None:
    image = _write(tmp_path / "ex.png", np.full((16, 16, 3), 200, np.uint8))
    (tmp_path / "empty.png").write_bytes(b"")
    (tmp_path / "corrupt.png").write_bytes(b"not a png at all")
    _write(tmp_path / "zero.png", np.zeros((16, 16), np.uint8))
    _write(tmp_path / "small.png", np.full((8, 8), 255, np.uint8))
    query = {
        "missing image": QuerySpec(label="target", kind="image", image=Path("nope.png")),
        "empty image file": QuerySpec(label="target", kind="image", image=Path("empty.png")),
        "corrupt image": QuerySpec(label="target", kind="image", image=Path("corrupt.png")),
        "empty mask": QuerySpec(label="target", kind="image", image=image,
                                mask=Path("zero.png")),
        "mask of another size": QuerySpec(label="target", kind="image", image=image,
                                          mask=Path("small.png")),
        "pixel outside": QuerySpec(label="target", kind="click", pixel=(170.0, 20.0)),
        "box outside": QuerySpec(label="target", kind="box", box=(100.0, 10.0, 170.0, 50.0)),
        "inverted box": QuerySpec(label="target", kind="box", box=(50.0, 10.0, 40.0, 50.0)),
        "simulated click": QuerySpec(label="target", kind="click", on="car"),
        "text without a text encoder": QuerySpec(label="target", kind="text", text="a car"),
    }[case]
    mission, vehicle, log = _mission(config=_config(query), query_base_dir=tmp_path)
    with pytest.raises(PreflightError, match=match):
        mission.run()
    assert vehicle.mode is FlightMode.DISARMED and vehicle.time == 0.0
    assert log.phases == [MissionPhase.PREFLIGHT]


def test_relative_example_images_are_taken_from_the_scenario_folder(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """On every path (hardware included) `image = "red.png"` means the file beside the
    scenario, not in the working directory."""
    folder = tmp_path / "scenarios"
    folder.mkdir()
    _write(folder / "red.png", np.full((16, 16, 3), RED[::-1], np.uint8))
    monkeypatch.chdir(tmp_path)  # the working directory has no red.png
    config = _config(QuerySpec(label="target", kind="image", image=Path("red.png")),
                     QuerySpec(label="ground", kind="click", pixel=(10.0, 110.0)))
    mission, vehicle, _ = _mission(config=config, query_base_dir=folder)
    report = mission.run()
    assert report.completed and report.tracked_frames >= 0.8 * report.frames
    mission, vehicle, _ = _mission(config=config, query_base_dir=None)
    with pytest.raises(PreflightError, match="red.png does not exist"):
        mission.run()
