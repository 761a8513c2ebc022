"""The follower state machine and its closed loop, on a kinematic vehicle and a fake camera."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from fan_core.config import ServoConfig, TrackingConfig
from fan_core.control.servo import CameraMount
from fan_core.estimation.target_filter import GroundMeasurement, TargetEstimate, TargetFilter
from fan_core.follower import (
    Follower,
    FollowerState,
    _Lookalike,
    _recast,
    _Sighting,
    _steady_velocity,
    _Track,
)
from fan_core.perception.pipeline import PerceptionState
from fan_core.perception.prior import Lookalike, TargetPrior
from fan_core.types import CameraIntrinsics, Detections, FlightMode, Frame, Pose
from fan_core.vehicle.kinematic import KinematicVehicle

K = CameraIntrinsics.from_fovy(60.0, 160, 120)


@dataclass
class FakeResult:
    target: Detections
    state: PerceptionState = PerceptionState.TRACKING
    centroid: tuple[float, float] | None = None
    visible_fraction: float = 1.0
    size_px: float = 0.0
    rejected: int = 0
    lookalikes: tuple = ()
    detector_ran: bool = False


class ProjectingPerception:
    """Reports the true target as a small square mask, unless `hidden` says otherwise.

    report_at: report the target at this world point instead (a look-alike the tracker
    jumped onto). lookalikes: world points reported as objects like the target. Keeps
    the priors it was given and counts drop() calls."""

    def __init__(self, vehicle: KinematicVehicle, k: CameraIntrinsics = K) -> None:
        self.vehicle = vehicle
        self.k = k
        self.target = np.zeros(3)
        self.hidden = False
        self.report_at: np.ndarray | None = None
        self.lookalikes: list[np.ndarray] = []
        self.priors: list = []
        self.drops = 0

    def drop(self) -> None:
        self.drops += 1

    def _pixel(self, point: np.ndarray) -> tuple[float, float]:
        pose = CameraMount.downward().camera_pose(self.vehicle.position, np.array([1.0, 0, 0, 0]))
        u, v = self.k.project((pose.rotation().T @ (point - pose.position))[None])[0]
        return float(u), float(v)

    def process(self, frame: Frame, prior=None) -> FakeResult:
        self.priors.append(prior)
        k = self.k
        empty = Detections.empty(k.height, k.width, ("target",))
        looks = tuple(Lookalike(self._pixel(p), 25.0) for p in self.lookalikes)
        u, v = self._pixel(self.target if self.report_at is None else self.report_at)
        half = max(2, int(round(2 * k.width / 160)))  # the same object at any resolution
        if self.hidden or not (half <= u < k.width - half and half <= v < k.height - half):
            return FakeResult(empty, PerceptionState.LOST, lookalikes=looks)
        mask = np.zeros((1, k.height, k.width), bool)
        mask[0, int(v) - half:int(v) + half + 1, int(u) - half:int(u) + half + 1] = True
        # Sub-pixel, as a real mask's centroid over many pixels is.
        return FakeResult(Detections.from_masks(mask, np.array([0.9]), np.array([0]),
                                                ("target",)), centroid=(u, v),
                          size_px=2.0 * half + 1.0, lookalikes=looks)


def _run(follower: Follower, vehicle: KinematicVehicle, perception: ProjectingPerception,
         duration: float, target_velocity=(0.0, 0.0), hidden=lambda t: False, dt=0.01,
         frame_every=3, camera_pose=None):
    frame_index, states = 0, []
    k = perception.k
    image = np.zeros((k.height, k.width, 3), np.uint8)
    for i in range(int(duration / dt)):
        vehicle.step(dt)
        perception.target[:2] += np.asarray(target_velocity) * dt
        if i % frame_every == 0:
            perception.hidden = hidden(vehicle.time)
            step = follower.on_frame(Frame(image, vehicle.time, k, camera_pose, frame_index))
            frame_index += 1
            states.append((vehicle.time, step.state))
    return states


def _make(kind="p", feedforward=True, k=K, **tracking):
    vehicle = KinematicVehicle()
    perception = ProjectingPerception(vehicle, k)
    servo = ServoConfig(kind=kind, kp=1.2, ki=0.4 if kind == "pid" else 0.0, integral_limit=4.0,
                        filter_cutoff_hz=3.0, max_speed_mps=3.0, feedforward=feedforward)
    return vehicle, perception, Follower(vehicle, perception, servo, altitude_m=4.0,
                                         tracking=TrackingConfig(**tracking))


def test_takeoff_then_acquire_then_follow():
    vehicle, perception, follower = _make()
    perception.target[:] = [0.5, 0.3, 0.0]
    follower.start()
    assert follower.state is FollowerState.TAKEOFF
    states = _run(follower, vehicle, perception, 8.0)
    seen = [s for _, s in states]
    assert seen[0] is FollowerState.TAKEOFF
    assert FollowerState.FOLLOW in seen
    assert vehicle.position[2] == pytest.approx(4.0, abs=0.1)
    np.testing.assert_allclose(vehicle.position[:2], [0.5, 0.3], atol=0.05)


@pytest.mark.parametrize("kind,feedforward,lag_range", [
    ("p", False, (0.5, 1.1)),     # P alone lags by about v / kp = 0.83 m
    ("pid", False, (-0.3, 0.3)),  # the integral takes most of that lag away
    ("p", True, (-0.05, 0.05)),   # the estimated velocity as feedforward: no lag
    ("pid", True, (-0.05, 0.05)),
])
def test_follows_moving_target(kind, feedforward, lag_range):
    vehicle, perception, follower = _make(kind, feedforward)
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    _run(follower, vehicle, perception, 10.0, target_velocity=(1.0, 0.0))
    lag = perception.target[0] - vehicle.position[0]
    assert lag_range[0] < lag < lag_range[1]
    est = follower.estimate
    assert est is not None
    np.testing.assert_allclose(est.velocity, [1.0, 0.0], atol=0.02)
    np.testing.assert_allclose(est.position, perception.target[:2], atol=0.05)


def test_hovers_while_lost_and_resumes_without_coasting():
    vehicle, perception, follower = _make(coast_s=0.0)
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    states = _run(follower, vehicle, perception, 4.0, target_velocity=(0.5, 0.0),
                  hidden=lambda t: 7.0 < t < 8.0)
    lost = [(t, s) for t, s in states if s is FollowerState.LOST]
    assert lost and 7.0 <= lost[0][0] <= 7.1
    # While lost, no prediction (0.5 m/s on) is flown: the follower brakes and holds over
    # the last sighting, which it had just passed.
    lost_cmds = [c for c in vehicle.commands if 7.1 < c.timestamp < 7.95]
    assert lost_cmds and all(abs(c.velocity[1]) < 1e-9 for c in lost_cmds)
    assert all(abs(c.velocity[0]) < 0.2 for c in lost_cmds)
    assert abs(lost_cmds[-1].velocity[0]) < 0.1
    assert states[-1][1] is FollowerState.FOLLOW


def test_coasts_along_the_prediction_while_hidden_then_hovers():
    """Hidden for 1 s (within coast_s): the follower flies on at the target's speed and
    is over it when it reappears. Hidden for longer than coast_s: it hovers after it."""
    vehicle, perception, follower = _make(coast_s=1.5)
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    _run(follower, vehicle, perception, 3.0, target_velocity=(0.8, 0.0))
    states = _run(follower, vehicle, perception, 2.0, target_velocity=(0.8, 0.0),
                  hidden=lambda t: t < 10.0)
    hidden = [c for c in vehicle.commands if 9.1 < c.timestamp < 9.95]
    assert all(abs(c.velocity[0] - 0.8) < 0.1 for c in hidden)
    assert abs(perception.target[0] - vehicle.position[0]) < 0.1
    assert states[-1][1] is FollowerState.FOLLOW
    # Now hidden for 3 s: 1.5 s of coasting, then a hover.
    states = _run(follower, vehicle, perception, 3.0, target_velocity=(0.8, 0.0),
                  hidden=lambda t: True)
    coast = [c for c in vehicle.commands if 11.1 < c.timestamp < 12.4]
    hover = [c for c in vehicle.commands if 12.6 < c.timestamp]
    assert coast and all(abs(c.velocity[0] - 0.8) < 0.1 for c in coast)
    assert hover and all(np.allclose(c.velocity[:2], 0.0) for c in hover)
    assert states[-1][1] is FollowerState.LOST


def test_landing_reaches_done():
    vehicle, perception, follower = _make()
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    follower.finish()
    states = _run(follower, vehicle, perception, 6.0)
    assert states[-1][1] is FollowerState.DONE
    assert vehicle.mode is FlightMode.LANDED


def test_failsafe_stops_commanding():
    vehicle, perception, follower = _make()
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    n = len(vehicle.commands)
    vehicle.mode = FlightMode.FAILSAFE
    step = follower.on_frame(Frame(np.zeros((K.height, K.width, 3), np.uint8), vehicle.time, K))
    assert step.state is FollowerState.FAILSAFE and step.command is None
    assert len(vehicle.commands) == n


def test_missed_frame_while_tracking_follows_the_prediction():
    vehicle, perception, follower = _make()
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    _run(follower, vehicle, perception, 2.0, target_velocity=(1.0, 0.0))
    before = vehicle.commands[-1].velocity.copy()
    assert before[0] > 0.3
    blank = np.zeros((K.height, K.width, 3), np.uint8)
    original = perception.process
    perception.process = lambda frame, prior=None: FakeResult(  # type: ignore[method-assign]
        Detections.empty(K.height, K.width, ("target",)), PerceptionState.TRACKING)
    step = follower.on_frame(Frame(blank, vehicle.time + 0.03, K))
    assert step.state is FollowerState.FOLLOW and step.predicted
    np.testing.assert_allclose(step.command.velocity[:2], before[:2], atol=0.05)
    perception.process = original  # type: ignore[method-assign]


def test_a_jump_the_motion_gate_refuses_is_reported_not_followed():
    """The tracker jumps onto a look-alike 1.5 m away: the follower counts it, tells
    perception to drop that track, and flies on along the prediction."""
    vehicle, perception, follower = _make()
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    _run(follower, vehicle, perception, 2.0, target_velocity=(0.8, 0.0))
    perception.report_at = perception.target + np.array([0.0, 1.5, 0.0])
    steps = []
    image = np.zeros((K.height, K.width, 3), np.uint8)
    for _ in range(10):
        vehicle.step(1 / 30)
        perception.target[0] += 0.8 / 30
        perception.report_at[0] += 0.8 / 30
        steps.append(follower.on_frame(Frame(image, vehicle.time, K)))
    assert all(s.rejected == 1 and s.predicted for s in steps)
    assert follower.rejected_jumps == 10 and perception.drops == 10
    assert all(abs(s.command.velocity[1]) < 0.05 for s in steps)  # not towards the twin
    assert abs(follower.estimate.position[1] - perception.target[1]) < 0.05


def test_the_camera_pose_comes_from_the_vehicle_state_and_the_mount():
    """A frame's own camera_pose (a simulator's exact pose) is never used: hardware has
    none. A wrong one changes nothing."""
    runs = []
    for pose in (None, Pose(np.array([5.0, 5.0, 1.0]), np.array([0.0, 1.0, 0.0, 0.0]))):
        vehicle, perception, follower = _make()
        perception.target[:] = [0.6, -0.4, 0.0]
        follower.start()
        _run(follower, vehicle, perception, 8.0, camera_pose=pose)
        runs.append(vehicle.position.copy())
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-12)
    np.testing.assert_allclose(runs[0][:2], [0.6, -0.4], atol=0.02)


def test_prior_projects_the_estimate_into_the_frame():
    vehicle, perception, follower = _make()
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    _run(follower, vehicle, perception, 2.0, target_velocity=(0.5, 0.3))
    prior = perception.priors[-1]
    assert prior.positioned and prior.px_per_m == pytest.approx(K.fx / 4.0, rel=0.02)
    np.testing.assert_allclose(prior.center_px, perception._pixel(perception.target), atol=1.0)
    # The gate is at least gate_min_m (0.3 m) wide on the ground.
    assert 0.3 * prior.px_per_m <= prior.radius_px <= 1.0 * prior.px_per_m


def test_the_same_follower_at_any_resolution():
    """Settings are in metres and target sizes: cameras with 4 and 48 times the pixels of
    160 x 120 follow the same way, through a loss too."""
    tracks = []
    for k in (K, CameraIntrinsics.from_fovy(60.0, 320, 240),
              CameraIntrinsics.from_fovy(60.0, 1280, 720)):
        vehicle, perception, follower = _make(k=k)
        follower.start()
        _run(follower, vehicle, perception, 6.0)
        _run(follower, vehicle, perception, 3.0, target_velocity=(1.0, 0.5),
             hidden=lambda t: 7.5 < t < 8.2)
        tracks.append((vehicle.position[:2].copy(), perception.priors[-1].radius_px / k.fx))
    for position, gate in tracks[1:]:
        np.testing.assert_allclose(position, tracks[0][0], atol=0.03)
        assert gate == pytest.approx(tracks[0][1], rel=0.1)  # the same gate on the ground


def test_coasting_stops_after_coast_m():
    vehicle, perception, follower = _make(coast_s=10.0, coast_m=1.0)
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    _run(follower, vehicle, perception, 2.0, target_velocity=(1.0, 0.0))
    lost_at = vehicle.position[0]
    _run(follower, vehicle, perception, 3.0, target_velocity=(1.0, 0.0), hidden=lambda t: True)
    # Flew on about 1 m (plus braking), then hovered.
    assert 0.9 < vehicle.position[0] - lost_at < 1.6
    assert np.allclose(vehicle.commands[-1].velocity[:2], 0.0)


def test_look_alikes_seen_while_tracking_are_avoided_later():
    vehicle, perception, follower = _make()
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    twin = np.array([1.0, 0.6, 0.0])
    perception.lookalikes = [twin]
    _run(follower, vehicle, perception, 0.5)
    prior = perception.priors[-1]
    assert len(prior.avoid_px) == 1
    u, v, r = prior.avoid_px[0]
    np.testing.assert_allclose((u, v), perception._pixel(twin), atol=1.0)
    assert prior.avoided(perception._pixel(twin)) and not prior.avoided(
        perception._pixel(perception.target))


class GatingPerception(ProjectingPerception):
    """As the real pipeline does with a prior: a target outside the gate (or on a known
    look-alike) is not reported as the target but as an object like it."""

    def process(self, frame: Frame, prior=None) -> FakeResult:
        result = super().process(frame, prior)
        if not len(result.target) or prior is None or prior.accepts(result.centroid):
            return result
        empty = Detections.empty(self.k.height, self.k.width, ("target",))
        return FakeResult(empty, PerceptionState.REDETECTING,
                          lookalikes=(Lookalike(result.centroid, 25.0),))


def _shove(t: float, start: float, distance: float, duration: float) -> float:
    """Minimum-jerk push: how a hand moves a brick (fan_sim's bursts motion)."""
    x = min(max((t - start) / duration, 0.0), 1.0)
    return distance * (10 * x ** 3 - 15 * x ** 4 + 6 * x ** 5)


@pytest.mark.parametrize("distance,duration", [(3.0, 1.2), (3.5, 1.4), (4.0, 1.6)])
def test_a_shoved_target_is_found_again_where_it_stopped(distance, duration):
    """A brick shoved by hand: from rest to a peak speed of 1.9 d / T and to rest again in
    T. The estimate cannot brake that hard and its prediction runs on past the brick,
    which is refused and recorded as a look-alike meanwhile (never seen beside the
    target: not a sure one). Beyond the coast bounds the search looks around the last
    sighting and follows the brick again, lying in plain view."""
    vehicle = KinematicVehicle()
    perception = GatingPerception(vehicle)
    servo = ServoConfig(kind="p", kp=1.2, max_speed_mps=0.5)  # slower than the shove
    follower = Follower(vehicle, perception, servo, altitude_m=4.0)
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    image = np.zeros((K.height, K.width, 3), np.uint8)
    t0, start, states = vehicle.time + 0.2, perception.target[0], []
    for i in range(int(16.0 / 0.01)):
        vehicle.step(0.01)
        perception.target[0] = start + _shove(vehicle.time, t0, distance, duration)
        if i % 3 == 0:
            states.append((vehicle.time, follower.on_frame(Frame(image, vehicle.time, K)).state))
    stopped = t0 + duration
    lost = [t for t, s in states if s is FollowerState.LOST]
    back = [t for t, s in states if s is FollowerState.FOLLOW and lost and t > lost[-1]]
    # Beyond the coast bounds (<= 1 s here), a hover of search_hover_s (3 s), then a flight back
    # at 0.5 m/s: within 6 s.
    assert back and back[0] - stopped < 6.0, (lost[:1], lost[-1:], back[:1])
    assert states[-1][1] is FollowerState.FOLLOW
    assert np.linalg.norm(vehicle.position[:2] - perception.target[:2]) < 0.05

def _shoved_hard(lookalike_at_rest: bool) -> tuple[list, float, Follower, GatingPerception]:
    """A brick thrown 1.5 m in 0.6 s (peak 4.7 m/s), followed at 3 m/s. lookalike_at_rest:
    a twin lies where it comes to rest, seen beside it before the throw (a sure
    look-alike)."""
    vehicle = KinematicVehicle()
    perception = GatingPerception(vehicle)
    servo = ServoConfig(kind="p", kp=1.2, max_speed_mps=3.0)
    follower = Follower(vehicle, perception, servo, altitude_m=4.0)
    follower.start()
    rest = np.array([1.5, 0.0, 0.0])
    if lookalike_at_rest:
        perception.lookalikes = [rest]
    _run(follower, vehicle, perception, 6.0)
    perception.lookalikes = []
    image = np.zeros((K.height, K.width, 3), np.uint8)
    t0, states = vehicle.time + 0.2, []
    for i in range(int(3.0 / 0.01)):
        vehicle.step(0.01)
        perception.target[0] = _shove(vehicle.time, t0, 1.5, 0.6)
        if i % 3 == 0:
            states.append((vehicle.time, follower.on_frame(Frame(image, vehicle.time, K)).state))
    return states, t0 + 0.6, follower, perception


def test_a_target_that_stops_harder_than_its_prediction_is_taken_where_it_stopped():
    """The prediction runs on past the brick; the report where it was last seen is taken
    (the prior's rest gate, the follower's `_stopped`) and followed from rest, not taken
    for a hidden target and predicted on away from it (lost for 2.2 s before)."""
    states, stopped, follower, perception = _shoved_hard(False)
    assert all(s is FollowerState.FOLLOW for _, s in states)
    assert follower.estimate is not None
    assert np.linalg.norm(follower.estimate.position - perception.target[:2]) < 0.05
    assert np.linalg.norm(follower.estimate.velocity) < 0.1
    assert np.linalg.norm(perception.vehicle.position[:2] - perception.target[:2]) < 0.3


def test_a_known_lookalike_where_the_target_stopped_is_not_taken_for_it():
    """The same throw with a twin lying where the brick lands: the rest gate's report is
    the known look-alike's place, refused; the brick is lost there for now."""
    states, stopped, _, _ = _shoved_hard(True)
    assert [s for t, s in states if stopped + 0.1 < t < stopped + 0.6] == \
        [FollowerState.LOST] * len([t for t, _ in states if stopped + 0.1 < t < stopped + 0.6])


class StaleTelemetry(KinematicVehicle):
    """Telemetry `lag_s` old, as an autopilot's state arrives behind the camera's frame."""

    def __init__(self, lag_s: float) -> None:
        super().__init__()
        self.lag_s = lag_s
        self._states: list = []

    def step(self, dt: float) -> None:
        super().step(dt)
        self._states.append(super().state())

    def state(self):
        old = [s for s in self._states if s.timestamp <= self.time - self.lag_s + 1e-9]
        return old[-1] if old else super().state()


class DelayedCommands(KinematicVehicle):
    """Commands take effect `delay_s` after they are sent (perception's latency)."""

    def __init__(self, delay_s: float) -> None:
        super().__init__()
        self.delay_s = delay_s
        self._queue: list = []

    def send_velocity(self, command) -> None:
        self._queue.append((self.time + self.delay_s, command))

    def step(self, dt: float) -> None:
        while self._queue and self._queue[0][0] <= self.time + 1e-9:
            super().send_velocity(self._queue.pop(0)[1])
        super().step(dt)


def _make_on(vehicle: KinematicVehicle, servo: dict | None = None, **tracking):
    perception = ProjectingPerception(vehicle)
    cfg = ServoConfig(kind="p", kp=1.2, filter_cutoff_hz=3.0, max_speed_mps=3.0,
                      **(servo or {}))
    return perception, Follower(vehicle, perception, cfg, altitude_m=4.0,
                                tracking=TrackingConfig(**tracking))


@pytest.mark.parametrize("at_capture,bound", [(True, (0.0, 0.005)), (False, (0.045, 0.055))])
def test_frames_are_cast_with_the_vehicles_state_at_capture(at_capture, bound):
    """Telemetry 50 ms older than the frame, the vehicle following a 1 m/s target: cast
    with the state read, the target's estimate lags by v x 50 ms; with the state
    extrapolated to the frame's capture time, it does not."""
    vehicle = StaleTelemetry(lag_s=0.05)
    perception, follower = _make_on(vehicle, pose_at_capture=at_capture)
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    _run(follower, vehicle, perception, 8.0, target_velocity=(1.0, 0.0))
    est = follower.estimate
    assert est is not None
    # The estimate is stamped with the last frame's time, the target has moved on by dt.
    lag = perception.target[0] - 0.01 - est.position[0]
    assert bound[0] <= lag <= bound[1]


@pytest.mark.parametrize("ready,bound", [(True, (-0.005, 0.005)), (False, (0.04, 0.06))])
def test_the_frame_is_cast_with_the_state_read_once_its_result_exists(ready, bound):
    """Telemetry 50 ms old, no extrapolation, perception taking 60 ms, a target at 1 m/s:
    read again once the result exists (the source's `result_ready` lets the 60 ms pass
    first), the telemetry covers the frame's capture and the cast is exact; read only
    when perception started, the estimate lags by v x 50 ms."""
    vehicle = StaleTelemetry(lag_s=0.05)
    perception, follower = _make_on(vehicle, pose_extrapolation_s=0.0)
    def perceive(frame: Frame | None = None) -> None:  # 60 ms, the telemetry on meanwhile
        for _ in range(6):
            vehicle.step(0.01)

    if ready:
        follower.result_ready = perceive
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    image = np.zeros((K.height, K.width, 3), np.uint8)
    captured = perception.target.copy()
    for i in range(900):
        vehicle.step(0.01)
        perception.target[0] += 0.03  # 3 cm per 10 ms step: 1 m/s with the 60 ms
        if i % 3 == 0:
            captured = perception.target.copy()
            follower.on_frame(Frame(image, vehicle.time, K, None, i))
            if not ready:
                perceive()  # the same time passes, after the follower read
    est = follower.estimate
    assert est is not None
    assert bound[0] <= captured[0] - est.position[0] <= bound[1]


def _circle_error(vehicle: KinematicVehicle, follower: Follower,
                  perception: ProjectingPerception, frame_every: int) -> float:
    """RMS distance to a target driving a 2 m circle at 1 m/s, a frame every
    `frame_every` 10 ms steps."""
    dt, errors = 0.01, []
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    image = np.zeros((K.height, K.width, 3), np.uint8)
    for i in range(2000):
        vehicle.step(dt)
        a = 0.5 * vehicle.time
        perception.target[:2] = [2.0 * math.sin(a), 2.0 - 2.0 * math.cos(a)]
        if i % frame_every == 0:
            follower.on_frame(Frame(image, vehicle.time, K, None, i))
        if i >= 1000:
            errors.append(np.linalg.norm(perception.target[:2] - vehicle.position[:2]))
    return float(np.sqrt(np.mean(np.square(errors))))


@pytest.mark.parametrize("period_s", [0.1, 0.3])
def test_the_servo_acts_where_target_and_vehicle_will_be_when_the_command_lands(period_s):
    """Each command takes effect a frame period after its frame (a busy pipeline):
    predicting the target and the vehicle to the command's effect ("auto": perception's
    measured period) follows a circling target closer than acting on where they were."""
    errors = {}
    for latency in ("auto", 0.0):
        vehicle = DelayedCommands(delay_s=period_s)
        # (the lead matched to the kinematic vehicle's 0.15 s response)
        # (and no plan, which would lead it too: 0.187 against 0.190 m at 0.3 s)
        perception, follower = _make_on(vehicle, servo={
            "latency_s": latency, "feedforward_lead_s": 0.15, "plan_min_period_s": 1e6})
        errors[latency] = _circle_error(vehicle, follower, perception,
                                        round(period_s / 0.01))
    # measured: 0.095 against 0.115 m at 0.1 s, 0.209 against 0.268 m at 0.3 s
    assert errors["auto"] < 0.9 * errors[0.0]


def _slow_results(plan_min_period_s: float, period_s: float = 0.7) -> tuple[float, float, list]:
    """A 1 m/s target, a result every `period_s`, each taking effect `period_s` after its
    frame: (RMS distance over the last 10 s, fraction of that time the vehicle hovered,
    the commands sent)."""
    vehicle = DelayedCommands(delay_s=period_s)
    perception, follower = _make_on(vehicle, servo={"plan_min_period_s": plan_min_period_s,
                                                    "feedforward_lead_s": 0.15})
    sent: list = []
    send = vehicle.send_velocity
    vehicle.send_velocity = lambda c: (sent.append(c), send(c))[1]  # type: ignore[method-assign]
    dt, every = 0.01, round(period_s / 0.01)
    follower.start()
    _run(follower, vehicle, perception, 20.0, frame_every=every)
    image = np.zeros((K.height, K.width, 3), np.uint8)
    errors, hovering = [], 0
    for i in range(2000):
        vehicle.step(dt)
        perception.target[0] += 1.0 * dt
        if i % every == 0:
            follower.on_frame(Frame(image, vehicle.time, K, None, i))
        if i >= 1000:
            errors.append(np.linalg.norm(perception.target[:2] - vehicle.position[:2]))
            hovering += vehicle.mode is FlightMode.HOLD
    return float(np.sqrt(np.mean(np.square(errors)))), hovering / 1000, sent


def test_results_seconds_apart_are_flown_along_the_plan_not_hovered_between() -> None:
    """A result every 0.7 s (a command goes stale after 0.5 s): without a plan the
    vehicle hovers between results, falls behind and loses the target; with one it flies
    on along the prediction (as far as it is better than coast_std_m, then holds the
    plan's last velocity until the next result)."""
    rms_off, hover_off, _ = _slow_results(plan_min_period_s=1e6)
    rms_on, hover_on, sent = _slow_results(plan_min_period_s=0.2)
    # measured: hovering 0.27 -> 0.00 of the time, RMS distance 5.8 -> 0.0001 m
    assert hover_off > 0.2 and hover_on == 0.0
    assert rms_on < 0.1 * rms_off
    planned = [c for c in sent if c.plan is not None]
    assert len(planned) > 0.9 * len(sent)
    assert planned[-1].velocity_at(planned[-1].plan_s)[0] == pytest.approx(1.0, abs=0.1)


def test_results_at_the_camera_rate_carry_no_plan() -> None:
    _, _, sent = _slow_results(plan_min_period_s=0.2, period_s=0.03)
    assert sent and all(c.plan is None for c in sent)


@pytest.mark.parametrize("climb_m", [0.0, 1.0])
def test_the_altitude_band_climbs_while_the_target_is_near_the_edge(climb_m):
    """A target 1.8 m ahead (0.78 of the way to the image's top at 4 m) with `climb_m`:
    the follower climbs while it closes in, within the band, and comes back down over
    the target; without the band it holds its altitude."""
    vehicle = KinematicVehicle()
    perception, follower = _make_on(vehicle, servo={"climb_m": climb_m, "climb_rate_mps": 1.0})
    follower.start()
    _run(follower, vehicle, perception, 6.0)  # take off and acquire over the origin
    perception.target[:] = [1.8, 0.0, 0.0]  # ahead: towards the image's top
    heights = []
    for _ in range(40):
        _run(follower, vehicle, perception, 0.1)
        heights.append(vehicle.position[2])
    _run(follower, vehicle, perception, 6.0)
    if climb_m == 0:
        assert max(heights) < 4.05
    else:
        assert 4.2 < max(heights) <= 4.0 + climb_m + 0.05
    assert vehicle.position[2] == pytest.approx(4.0, abs=0.05)
    np.testing.assert_allclose(vehicle.position[:2], [1.8, 0.0], atol=0.05)


@pytest.mark.parametrize("climb_m", [0.0, 1.0])
def test_the_altitude_band_climbs_while_the_target_is_lost_past_the_coast(climb_m):
    """A target hidden for 6 s (coast_s 1.5 s): the follower holds its altitude while it
    coasts, then climbs at climb_rate_mps to widen its view, up to climb_m; seen again, it
    comes back down. Hidden from the start, it holds: that is where it was told to look."""
    vehicle = KinematicVehicle()
    servo = {"climb_m": climb_m, "climb_rate_mps": 0.5}
    perception, follower = _make_on(vehicle, servo=servo, coast_s=1.5)
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    t0, heights = vehicle.time, []
    for _ in range(60):
        _run(follower, vehicle, perception, 0.1, hidden=lambda t: True)
        heights.append((vehicle.time - t0, vehicle.position[2]))
    coasting = [z for dt, z in heights if dt < 1.5]
    climbing = [z for dt, z in heights if 2.5 < dt < 3.0]
    assert max(coasting) < 4.02
    if climb_m == 0:
        assert max(z for _, z in heights) < 4.02
    else:
        # 0.5 m/s from the coast's end, behind the altitude loop's lag
        assert 4.2 < max(climbing) < 4.6
        assert heights[-1][1] == pytest.approx(4.0 + climb_m, abs=0.05)
    _run(follower, vehicle, perception, 6.0)
    assert follower.state is FollowerState.FOLLOW
    assert vehicle.position[2] == pytest.approx(4.0, abs=0.05)

    vehicle = KinematicVehicle()
    perception, follower = _make_on(vehicle, servo=servo)
    follower.start()
    _run(follower, vehicle, perception, 12.0, hidden=lambda t: True)
    assert vehicle.position[2] == pytest.approx(4.0, abs=0.02)


class OffsetClockVehicle(KinematicVehicle):
    """A vehicle whose states carry its own clock (PX4's boot time): `offset` s ahead."""

    def __init__(self, offset: float) -> None:
        super().__init__()
        self.offset = offset

    def state(self):
        from dataclasses import replace
        vs = super().state()
        return replace(vs, timestamp=vs.timestamp + self.offset)


@pytest.mark.parametrize("offset", [0.0, 4.1, -250.0])
def test_a_vehicle_on_its_own_clock_is_followed_alike(offset):
    """Frames on the simulator's (or camera's) clock, states on the vehicle's: the pose
    at capture time and the command lead must not mix them (a 4 s gap under PX4 cast
    every frame with the oldest state kept and led the vehicle 4 s backwards)."""
    vehicle = OffsetClockVehicle(offset)
    perception = ProjectingPerception(vehicle)
    servo = ServoConfig(kind="p", kp=1.2, max_speed_mps=3.0)
    follower = Follower(vehicle, perception, servo, altitude_m=4.0)
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    _run(follower, vehicle, perception, 10.0, target_velocity=(1.0, 0.0))
    assert abs(perception.target[0] - vehicle.position[0]) < 0.05
    np.testing.assert_allclose(follower.estimate.velocity, [1.0, 0.0], atol=0.02)


GROUND_RGB, ROOF_RGB = (90, 110, 70), (180, 180, 195)


def _tunnel_image(vehicle: KinematicVehicle, x0: float, x1: float, roof=ROOF_RGB):
    """The fake camera's view of a ground of GROUND_RGB with a tunnel's roof over
    x0..x1, |y| <= 0.4 (world, m)."""
    pose = CameraMount.downward().camera_pose(vehicle.position, np.array([1.0, 0, 0, 0]))
    corners = np.array([[x0, -0.4, 0.0], [x1, -0.4, 0.0], [x1, 0.4, 0.0], [x0, 0.4, 0.0]])
    px = K.project((pose.rotation().T @ (corners - pose.position).T).T)
    image = np.empty((K.height, K.width, 3), np.uint8)
    image[:] = GROUND_RGB
    cv2.fillPoly(image, [np.round(px).astype(np.int32)], roof)
    return image


def _through_tunnel(follower, vehicle, perception, length, roof=ROOF_RGB):
    """The target drives at 0.8 m/s through a tunnel of `length` (m) that starts 1 m ahead
    of it; returns the follower's distance behind it as it comes out, and the commands
    given while it was hidden."""
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    x0, x1, speed, dt = 1.0, 1.0 + length, 0.8, 0.01
    for i in range(int((length + 1.5) / speed / dt)):
        vehicle.step(dt)
        perception.target[0] += speed * dt
        if i % 3 == 0:
            perception.hidden = x0 <= perception.target[0] <= x1
            follower.on_frame(Frame(_tunnel_image(vehicle, x0, x1, roof), vehicle.time, K))
            if perception.target[0] >= x1:
                return perception.target[0] - vehicle.position[0]
    raise AssertionError("the target never came out")


@pytest.mark.parametrize("cover_s,roof,behind_m", [
    (20.0, ROOF_RGB, (-0.3, 0.3)),    # the roof is not the ground: coasts to the exit
    (0.0, ROOF_RGB, (2.0, 3.5)),      # no cover: hovers 1.5 s after it went under
    (20.0, GROUND_RGB, (2.0, 3.5)),   # a roof the ground's colour cannot be told from it
    (20.0, (117, 143, 91), (2.0, 3.5)),  # nor one of its hue 1.3x brighter (other light)
])
def test_a_long_tunnel_is_coasted_through_while_the_prediction_is_under_its_roof(
        cover_s, roof, behind_m):
    """A 4 m tunnel at 0.8 m/s hides the target for 5 s, coast_s is 1.5 s: the coast goes
    on while the prediction still lies on what hid the target (the roof's colour), so the
    follower is over the target as it comes out, not 2-3 m behind."""
    vehicle, perception, follower = _make(coast_s=1.5, coast_cover_s=cover_s)
    behind = _through_tunnel(follower, vehicle, perception, 4.0, roof)
    assert behind_m[0] <= behind <= behind_m[1]


def _through_a_4m_tunnel(vehicle: KinematicVehicle, perception: ProjectingPerception,
                         cover_s: float) -> Iterator[Follower]:
    """A P follower 4 m up (coast_s 1.5 s, `coast_cover_s`) over a target that drives at
    0.8 m/s 1 m to a 4 m tunnel, through it and 2 m on: the follower after each frame."""
    servo = ServoConfig(kind="p", kp=1.2, filter_cutoff_hz=3.0, max_speed_mps=3.0)
    follower = Follower(vehicle, perception, servo, altitude_m=4.0,
                        tracking=TrackingConfig(coast_s=1.5, coast_cover_s=cover_s))
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    for i in range(int(7.0 / 0.8 / 0.01)):
        vehicle.step(0.01)
        perception.target[0] += 0.8 * 0.01
        if i % 3 == 0:
            perception.hidden = 1.0 <= perception.target[0] <= 5.0
            follower.on_frame(Frame(_tunnel_image(vehicle, 1.0, 5.0), vehicle.time, K))
            yield follower


class TwinAtTheExit(ProjectingPerception):
    """A twin parked in the open: while the target is hidden, it is what a re-detection
    finds (reported as the target); beside the visible target it is a look-alike."""

    def __init__(self, vehicle: KinematicVehicle, twin: np.ndarray) -> None:
        super().__init__(vehicle)
        self.twin = twin

    def process(self, frame: Frame, prior=None) -> FakeResult:
        if not self.hidden:
            self.lookalikes = [self.twin]
            return super().process(frame, prior)
        self.lookalikes, self.report_at, self.hidden = [], self.twin, False
        try:
            return super().process(frame, prior)
        finally:
            self.report_at, self.hidden = None, True


@pytest.mark.parametrize("cover_s", [20.0, 0.0])
def test_a_twin_beside_a_long_tunnels_exit_is_not_taken_for_the_target(cover_s):
    """A twin parked beside a 4 m tunnel, 0.5 m before its exit and 0.5 m to the side,
    is in view while the target is still inside (5 s hidden, coast_s 1.5 s) and within
    the gate that the hiding has widened: nothing of the roof lies behind it, so it does
    not come out from under the cover, and staying put it is kept as a look-alike; the
    target is followed out. Without the cover the follower hovers short of the exit, and
    the twin, seen parked while the target was tracked, is still not taken: a report on a
    parked look-alike's spot, the target moving and predicted elsewhere, is the look-alike
    (`Follower._on_parked_lookalike`; before it, the twin was followed for 50+ frames)."""
    vehicle = KinematicVehicle()
    perception = TwinAtTheExit(vehicle, np.array([4.5, 0.5, 0.0]))
    on_twin = 0
    for follower in _through_a_4m_tunnel(vehicle, perception, cover_s):
        est = follower.estimate
        on_twin += est is not None and \
            float(np.linalg.norm(est.position - perception.twin[:2])) < 0.2
    assert on_twin == 0
    if cover_s > 0:
        assert np.linalg.norm(vehicle.position[:2] - perception.target[:2]) < 0.1


class GatedTwinAtTheExit(ProjectingPerception):
    """As the real pipeline's re-detection: a twin parked in the open, out of view until
    the hidden target has passed `in_view_x` (the follower flew on), is then a candidate,
    reported as the target where the prior accepts its pixel (its gate, its look-alikes
    and the follower's own check) and as a look-alike where it does not.
    `reported_twin`: frames it was reported as the target; `gated_twin`: frames its
    pixel lay inside the gate."""

    def __init__(self, vehicle: KinematicVehicle, twin: np.ndarray, in_view_x: float) -> None:
        super().__init__(vehicle)
        self.twin = twin
        self.in_view_x = in_view_x
        self.reported_twin = self.gated_twin = 0

    def process(self, frame: Frame, prior=None) -> FakeResult:
        if not self.hidden or self.target[0] < self.in_view_x:
            self.lookalikes = []  # not in view yet: it comes in as the follower flies on
            return super().process(frame, prior)
        pixel = self._pixel(self.twin)
        self.gated_twin += prior is not None and prior.contains(pixel)
        if prior is not None and not prior.accepts(pixel):
            self.lookalikes = [self.twin]
            return super().process(frame, prior)
        self.reported_twin += 1
        self.lookalikes, self.report_at, self.hidden = [], self.twin, False
        try:
            return super().process(frame, prior)
        finally:
            self.report_at, self.hidden = None, True


def test_a_twin_by_the_exit_is_never_reported_while_the_target_is_inside():
    """The twin 0.5 m before a 4 m tunnel's exit and 0.5 m to the side comes into view
    inside the gate that the hiding widened, but nothing of the roof lies behind it: the prior
    tells perception so (`TargetPrior.admits`), and it is reported as a look-alike, never
    as the target (refused only after perception had reported it, it was the reported
    target for 10 frames of this run before it was seen to stay put)."""
    vehicle = KinematicVehicle()
    perception = GatedTwinAtTheExit(vehicle, np.array([4.5, 0.5, 0.0]), 3.5)
    for _ in _through_a_4m_tunnel(vehicle, perception, 20.0):
        pass
    assert perception.gated_twin > 10
    assert perception.reported_twin == 0
    assert np.linalg.norm(vehicle.position[:2] - perception.target[:2]) < 0.1


def test_a_target_come_out_ahead_of_its_prediction_is_admitted_once_it_moves_on():
    """The target speeds up to 1.6 m/s inside a 4 m tunnel, its prediction going on at
    0.8, and is first seen 0.6 m past the exit: ground behind it, so the prior refuses
    it as not come out from under the roof; watched as a look-alike, it moves on as
    predicted and is taken for the target, then tracked on (its estimate within 0.1 m)."""
    vehicle = KinematicVehicle()
    perception = ProjectingPerception(vehicle)
    servo = ServoConfig(kind="p", kp=1.2, filter_cutoff_hz=3.0, max_speed_mps=3.0)
    follower = Follower(vehicle, perception, servo, altitude_m=4.0,
                        tracking=TrackingConfig(coast_s=1.5, coast_cover_s=20.0))
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    refused = taken = 0
    for i in range(int(7.0 / 0.01)):  # 2.5 s at 0.8 m/s, 4.5 s at 1.6
        vehicle.step(0.01)
        x = perception.target[0]
        perception.target[0] += (0.8 if x < 2.0 else 1.6) * 0.01
        if i % 3 == 0:
            perception.hidden = 1.0 <= perception.target[0] <= 5.6
            step = follower.on_frame(Frame(_tunnel_image(vehicle, 1.0, 5.0), vehicle.time, K))
            prior = perception.priors[-1]
            if not perception.hidden:
                pixel = perception._pixel(perception.target)
                refused += prior.admits is not None and not prior.admitted(pixel)
                taken += step.state is FollowerState.FOLLOW
    assert refused >= 1 and taken >= 30
    assert np.linalg.norm(follower.estimate.position - perception.target[:2]) < 0.1


class TwinWhileHidden(ProjectingPerception):
    """A twin parked on the ground, out of sight until the hidden target has passed
    `in_view_x` (the follower flew on): then it is what a re-detection finds (reported
    as the target)."""

    def __init__(self, vehicle: KinematicVehicle, twin: np.ndarray, in_view_x: float) -> None:
        super().__init__(vehicle)
        self.twin = twin
        self.in_view_x = in_view_x

    def process(self, frame: Frame, prior=None) -> FakeResult:
        if not self.hidden or self.target[0] < self.in_view_x:
            return super().process(frame, prior)
        self.report_at, self.hidden = self.twin, False
        try:
            return super().process(frame, prior)
        finally:
            self.report_at, self.hidden = None, True


@pytest.mark.parametrize("camera,height,point,floor", [
    ((0.0, 0.0, 4.5), 1.5, (1.0, 0.5), (1.5, 0.75)),   # 1.5 m up: 1.5x as far on the ground
    ((2.0, -1.0, 4.0), 0.0, (3.0, 1.0), (3.0, 1.0)),   # on the ground already
    ((1.0, 1.0, 3.0), 2.0, (1.0, 2.0), (1.0, 4.0)),    # 1 m below the camera: 3x as far
])
def test_a_point_cast_to_the_ground_and_back(camera, height, point, floor):
    pose = Pose(np.array(camera), np.array([1.0, 0.0, 0.0, 0.0]))
    got = _recast(np.array(point), pose, height, 0.0)
    assert got is not None
    np.testing.assert_allclose(got, floor, atol=1e-12)
    back = _recast(got, pose, 0.0, height)
    assert back is not None
    np.testing.assert_allclose(back, point, atol=1e-12)
    assert _recast(np.array(point), pose, camera[2] + 0.5, 0.0) is None  # above the camera


@pytest.mark.parametrize("twin_xy", [(2.2, 0.4), (2.6, -0.3)])
def test_a_lookalike_at_rest_taken_for_a_hidden_target_is_let_go(twin_xy):
    """A drone flying 1.5 m up at 1.5 m/s hides for 1.7 s (nothing to see it hide under);
    a twin parked on the ground beside its path, first seen then, lies within the hidden
    gate and is taken. Cast to the drone's height it moves with the camera; on the ground
    it stays put: on probation (0.3 s) it is let go, kept as a look-alike, and the drone
    is followed when it comes out (0.27-0.28 m behind it at the end). Before the
    probation the twin was followed to the end (2.2-2.7 m off the drone)."""
    vehicle = KinematicVehicle()
    twin = np.array([*twin_xy, 0.0])
    perception = TwinWhileHidden(vehicle, twin, in_view_x=1.6)
    servo = ServoConfig(kind="p", kp=1.2, filter_cutoff_hz=3.0, max_speed_mps=3.0,
                        target_height_m=1.5)
    follower = Follower(vehicle, perception, servo, altitude_m=4.5,
                        tracking=TrackingConfig(coast_s=3.0, coast_cover_s=0.0))
    perception.target[2] = 1.5
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    off_target, speed, dt = 0, 1.5, 0.01
    for i in range(int(5.5 / speed / dt)):  # 1 m in the open, 2.5 m hidden, 2 m out
        vehicle.step(dt)
        perception.target[0] += speed * dt
        if i % 3 == 0:
            perception.hidden = 1.0 <= perception.target[0] <= 3.5
            step = follower.on_frame(Frame(np.zeros((K.height, K.width, 3), np.uint8),
                                           vehicle.time, K, None, i))
            off_target += step.state is FollowerState.FOLLOW and not step.predicted and \
                float(np.linalg.norm(step.estimate.position - perception.target[:2])) > 0.5
    assert off_target <= 12  # the probation's frames, at most
    assert np.linalg.norm(vehicle.position[:2] - perception.target[:2]) < 0.5


def _square_result(u: int, v: int, half: int = 3) -> FakeResult:
    """A report whose mask is a square centred at (u, v), clipped by the image."""
    mask = np.zeros((1, K.height, K.width), bool)
    mask[0, max(v - half, 0):v + half + 1, max(u - half, 0):u + half + 1] = True
    return FakeResult(Detections.from_masks(mask, np.array([0.9]), np.array([0]),
                                            ("target",)), centroid=(float(u), float(v)))


@pytest.mark.parametrize("first_cut,verdict", [(True, "look-alike"), (False, "moving")])
def test_a_probation_judges_the_motion_from_a_whole_view(first_cut, verdict):
    """A twin parked on the ground comes into the image at its border while the target,
    predicted at 2 m/s, is lost: its cut mask's centre moves in by 0.2 m in 0.2 s as more
    of it comes into view, then stays put. Judged from the first, cut report it moved
    (0.2 m >= a quarter of 2 m/s x 0.3 s: taken for the target, as a drone parked past a
    tree's canopy was under `paper_dino`); judged from its first whole view it is at
    rest: a look-alike, let go."""
    vehicle = KinematicVehicle()
    follower = Follower(vehicle, ProjectingPerception(vehicle), ServoConfig(kind="p"),
                        altitude_m=4.0)
    pose = Pose(np.array([0.0, 0.0, 4.0]), np.array([1.0, 0.0, 0.0, 0.0]))
    track = _Track(filter=TargetFilter())
    track.size_m, track.last_seen = 0.3, _Sighting(9.4, np.array([0.0, -1.5]))
    follower._track, follower.state = track, FollowerState.LOST  # lost at the image's edge
    pred = TargetEstimate(10.0, np.array([2.0, -1.5]), np.array([2.0, 0.0]), np.zeros(2),
                          np.eye(6))
    reports = [(10.0, 0.0, _square_result(0, 60)), (10.1, 0.1, _square_result(1, 60)),
               (10.2, 0.2, _square_result(20, 60)), (10.3, 0.2, _square_result(20, 60)),
               (10.5, 0.2, _square_result(20, 60))]
    follower._put_on_probation(track, GroundMeasurement(10.0, np.zeros(2), np.eye(2)),
                               pred, pose, cut=first_cut)
    got = None
    for t, x, result in reports[1:]:
        m = GroundMeasurement(t, np.array([x, 0.0]), 0.01 * np.eye(2))
        got = follower._end_probation(m, result, 50.0, pose) or got
    assert got is not None and got.value == verdict


@pytest.mark.parametrize("state,probation", [
    (FollowerState.LOST, True),     # lost at the image's edge, not hidden: judged too
    (FollowerState.FOLLOW, False),  # followed: the gate and the motion decide alone
])
def test_a_target_lost_at_the_edge_taken_again_off_its_prediction_is_on_probation(
        state, probation):
    """Under `paper_dino` a drone lost at the image's edge as it went under a canopy (no
    hiding: its last view was cut by the border) was taken again 1.3 m off its prediction
    on a twin parked there, and followed for the rest of the run (407 false-lock frames):
    a probation is for any target lost, hidden or not."""
    vehicle = KinematicVehicle()
    follower = Follower(vehicle, ProjectingPerception(vehicle), ServoConfig(kind="p"),
                        altitude_m=4.0)
    track = _Track(filter=TargetFilter())
    track.size_m, track.last_seen = 0.3, _Sighting(9.4, np.array([0.0, -1.5]))
    follower._track, follower.state = track, state
    pred = TargetEstimate(10.0, np.array([2.0, -1.5]), np.array([2.0, 0.0]), np.zeros(2),
                          np.eye(6))
    pose = Pose(np.array([0.0, 0.0, 4.0]), np.array([1.0, 0.0, 0.0, 0.0]))
    follower._put_on_probation(track, GroundMeasurement(10.0, np.zeros(2), np.eye(2)), pred,
                               pose, cut=False)
    assert (follower._probation is not None) is probation


def test_a_target_that_stopped_while_hidden_is_followed_where_it_is_seen_at_rest():
    """A car at 1 m/s goes under a tree at x = 1 m, stops under it at 1.8 m and is seen
    again 1 s later, at rest (the follower, coasting on, sees it from elsewhere): 0.8+ m
    behind the prediction, on the way it came. At rest after its probation, it is not a
    look-alike but the target, stopped: followed there (a new motion, at rest; 0.03 m
    over it 3.7 s after it stopped), not let go while the prediction runs on (as a
    look-alike at rest aside from its way is: then the follower was lost at the end)."""
    vehicle, perception, follower = _make(coast_s=3.0, coast_cover_s=0.0)
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    t_stop, dt = None, 0.01
    for i in range(int(5.5 / dt)):
        vehicle.step(dt)
        if perception.target[0] < 1.8:
            perception.target[0] += 1.0 * dt
        elif t_stop is None:
            t_stop = vehicle.time
        if i % 3 == 0:
            perception.hidden = perception.target[0] >= 1.0 and \
                (t_stop is None or vehicle.time < t_stop + 1.0)
            follower.on_frame(Frame(np.zeros((K.height, K.width, 3), np.uint8),
                                    vehicle.time, K, None, i))
    assert t_stop is not None and vehicle.time - t_stop > 2.5
    assert follower.state is FollowerState.FOLLOW
    assert np.linalg.norm(vehicle.position[:2] - perception.target[:2]) < 0.15
    assert follower.estimate is not None and \
        np.linalg.norm(follower.estimate.velocity) < 0.1


def _swinging_track(last: tuple[float, float]) -> _Track:
    """A 1.2 m/s car's complete views over 1 s, the estimate swinging about its velocity
    (as under latency and an estimated pose), the last estimate `last`."""
    swings = [(1.2 + 0.5 * math.sin(7.0 * k), 0.2 * math.cos(5.0 * k)) for k in range(15)]
    track = _Track(filter=TargetFilter())
    for k, v in enumerate([*swings, last]):
        track.steady.append((k / 15.0, np.array(v)))
    clean = TargetFilter()
    clean.initialize(GroundMeasurement(1.0, np.zeros(2), 0.01 * np.eye(2)),
                     velocity=np.array(last))
    track.clean = clean
    return track


@pytest.mark.parametrize("last,steady", [
    ((0.04, 0.25), True),   # caught at a low swing at the tunnel's entrance: the mean
    ((1.30, 0.05), False),  # near the mean: the last estimate itself
])
def test_a_hidden_target_goes_on_at_its_steady_velocity_where_the_last_estimate_is_off(
        last, steady):
    got = _steady_velocity(_swinging_track(last))
    assert (got is not None) is steady
    if got is not None:
        assert abs(got[0] - 1.2) < 0.15 and abs(got[1]) < 0.1


@pytest.mark.parametrize("last,expected", [
    ((0.99, 0.015), (1.187, 0.018)),  # slowed as it slid under: on at the mean speed
    ((1.17, 0.0), None),            # within 8 %: the last estimate itself
])
def test_a_target_that_slowed_as_it_went_under_goes_on_at_its_mean_speed(last, expected):
    """Ideal views of a 1.2 m/s car, the last of them slowed by the roof it slides under
    (0.8 of it visible is still a complete view)."""
    track = _Track(filter=TargetFilter())
    for k in range(15):
        track.steady.append((k / 15.0, np.array([1.2, 0.0])))
    track.steady.append((1.0, np.array(last)))
    got = _steady_velocity(track)
    if expected is None:
        assert got is None
    else:
        assert got is not None
        np.testing.assert_allclose(got, expected, atol=0.01)


@pytest.mark.parametrize("rate_deg_s,last_speed", [
    (20.0, 1.2),   # rounding a corner, slowed as it slid under the canopy
    (-35.0, 2.0),  # the other way, faster, the last view at speed
])
def test_a_target_hidden_in_a_steady_turn_goes_on_at_its_last_heading(rate_deg_s, last_speed):
    """Ideal views of a 2 m/s drone turning steadily over 1 s: it goes on at the heading
    of the last view (the views' mean velocity lags it by half the turn) and their mean
    speed."""
    rate = math.radians(rate_deg_s)
    track = _Track(filter=TargetFilter())
    for k in range(16):
        t = k / 15.0
        speed = last_speed if k == 15 else 2.0
        track.steady.append((t, speed * np.array([math.cos(rate * t), math.sin(rate * t)])))
    got = _steady_velocity(track)
    assert got is not None
    heading = math.atan2(float(got[1]), float(got[0]))
    assert abs(math.degrees(heading - rate)) < 1.0  # the mean's is half the turn back
    mean_speed = (15 * 2.0 + last_speed) / 16
    assert abs(float(np.linalg.norm(got)) - mean_speed) < 1e-6


def test_a_swinging_estimate_is_no_turn():
    """The swings of `_swinging_track` (headings +-10 degrees about a straight line) keep
    the steady mean: the last heading of a fitted turn would be noise."""
    got = _steady_velocity(_swinging_track((0.04, 0.25)))
    assert got is not None and abs(float(got[1])) < 0.1


@pytest.mark.parametrize("offset,taken", [
    ((-0.77, 0.44), False),  # a twin parked 0.9 m behind the car two frames on
    ((0.05, -0.03), True),   # the car where its motion takes it
    ((-0.15, 0.0), True),    # its visible part's centroid lagging as it goes under
])
def test_a_report_beyond_the_targets_manoeuvre_is_refused_whatever_the_covariance(
        offset, taken):
    """A swollen covariance (under latency and an estimated pose: 1.4 m/s of velocity
    uncertainty) lets a 4-sigma gate take a twin 0.9 m behind the target 0.13 s after its
    last sighting; what a car can do in 0.13 s cannot."""
    _, _, follower = _make()
    f = TargetFilter()
    cov = 0.0004 * np.eye(2)
    f.initialize(GroundMeasurement(0.0, np.zeros(2), 0.01 * np.eye(2)),
                 velocity=np.array([1.2, 0.0]), velocity_std_mps=1.4)
    track = _Track(filter=f, size_m=0.3, last_seen=_Sighting(0.0, np.zeros(2)))
    dt = 0.132
    m = GroundMeasurement(dt, np.array([1.2 * dt, 0.0]) + np.array(offset), cov)
    assert f.gate(GroundMeasurement(dt, m.position, cov + follower._gate_floor(track))) <= 16.0
    assert follower._manoeuvrable(track, m, f.peek(dt)) is taken


@pytest.mark.parametrize("at_border,left", [(True, True), (False, False)])
def test_a_target_lost_from_a_view_cut_by_the_edge_left_the_view(at_border, left):
    """A car at 2.8 m/s driving out by the image's top: its last masks were cut by the
    border while the prediction's centre still lay 12 pixels inside (more than half its
    size). Taken as hidden, its estimate was rewound to a complete view 0.7 s old, from
    the corner before, and the prediction ran off the road; it left the view."""
    _, _, follower = _make()
    follower._track = _Track(filter=TargetFilter(), size_m=0.3, at_border=at_border)
    prior = TargetPrior(center_px=(80.0, 12.0), covariance_px=4.0 * np.eye(2), px_per_m=40.0)
    assert follower._left_view(K, prior) is left


def _manoeuvre_factors(follower: Follower, offsets_sigma: np.ndarray,
                       std_m: float = 0.1) -> list[float]:
    """The detector's factor for a run of innovations, each given in standard deviations
    of the predicted innovation (prediction and measurement `std_m` each)."""
    f = TargetFilter()
    cov = std_m ** 2 * np.eye(2)
    f.initialize(GroundMeasurement(0.0, np.zeros(2), cov))
    track = _Track(filter=f)
    pred = f.estimate()
    sd = math.sqrt(pred.position_covariance[0, 0] + std_m ** 2)
    return [follower._manoeuvre(track, GroundMeasurement(0.0, sd * np.asarray(o), cov), pred)
            for o in offsets_sigma]


def test_innovations_all_on_one_side_are_a_manoeuvre_and_noise_is_not():
    """car_3mps_r3 under paper_dino: innovations of 2-4 standard deviations outwards of a
    turn for five frames, then one outside the gate (the car lost in plain view). Such a
    run scales up the acceleration model from its second frame, more for a larger bias;
    white innovations of the model's own size seldom do, and little; the factor falls
    back when the bias ends."""
    _, _, follower = _make(manoeuvre_max_scale=3.0)
    biased = _manoeuvre_factors(follower, np.array([[2.5, 0.5]] * 5 + [[0.0, 0.0]] * 6))
    assert biased[0] == 1.0 and biased[1] > 1.05 and biased[4] > 1.4
    assert biased[-1] == 1.0
    strong = _manoeuvre_factors(follower, np.array([[4.0, 0.0]] * 5))
    assert strong[1] > 1.6 and 2.0 < strong[4] <= 3.0
    noise = _manoeuvre_factors(follower, np.random.default_rng(0).normal(size=(2000, 2)))
    assert np.mean(np.array(noise) > 1.0) < 0.02 and max(noise) < 1.5
    _, _, off = _make()  # off by default
    assert set(_manoeuvre_factors(off, np.array([[4.0, 0.0]] * 5))) == {1.0}
    # The same in sigmas, but 0.1 m in all (a tight model): the centroid sliding over a 3-D
    # target as the view tilts, not a manoeuvre.
    assert set(_manoeuvre_factors(follower, np.array([[4.0, 0.0]] * 5), std_m=0.0125)) == {1.0}


@pytest.mark.parametrize("twin_m,widened", [(0.8, False), (4.0, True)])
def test_no_manoeuvre_widens_the_gate_over_a_known_lookalike(twin_m, widened):
    """Under paper_dino a twin crossing the target's path in a corner, where the gate had
    widened for the turn, was followed for 64 frames: a look-alike within the widest gate
    the factor could give keeps the model's own."""
    _, _, follower = _make(manoeuvre_max_scale=3.0)
    twin = TargetFilter()
    twin.initialize(GroundMeasurement(0.0, np.array([twin_m, 0.0]), 0.01 * np.eye(2)))
    follower._lookalikes.append(_Lookalike(twin, size_m=0.3, last_seen=0.0, sure=True))
    factors = _manoeuvre_factors(follower, np.array([[4.0, 0.0]] * 5))
    assert (max(factors) > 2.0) is widened
    assert widened or set(factors) == {1.0}


def _circling_reports(noise: float, n: int = 300, rate_hz: float = 30.0):
    """Reports of a car on a 2 m circle at 3 m/s (4.5 m/s^2 towards the centre)."""
    rng = np.random.default_rng(1)
    for k in range(n):
        t = k / rate_hz
        a = 1.5 * t
        xy = np.array([2.0 * math.cos(a), 2.0 * math.sin(a)]) + rng.normal(0.0, noise, 2)
        yield GroundMeasurement(t, xy, 0.03 ** 2 * np.eye(2))


@pytest.mark.parametrize("noise", [0.0, 0.002, 0.01, 0.03])
def test_the_reports_white_noise_is_measured_and_a_turn_is_not_taken_for_it(noise):
    """The follower's estimate of its reports' white noise: each report off the line
    through its neighbours. A 4.5 m/s^2 turn bends that line by a dt^2 / 2 = 2.5 mm at
    30 Hz, which reads as 1.4 mm of noise on each axis: it adds to the noise, never
    hides it, and stays far under the 1 cm beyond which the feedforward's measured-noise
    estimate is not used."""
    _, _, follower = _make()
    track = _Track(TargetFilter())
    for m in _circling_reports(noise):
        follower._note_noise(track, m)
    measured = math.sqrt(track.white)
    turn = 4.5 * (1 / 30) ** 2 / 2 / math.sqrt(3)
    expected = math.hypot(noise, turn)
    assert 0.75 * expected < measured < 1.25 * expected
    assert track.white_n == 298


@pytest.mark.parametrize("noise,period_s,measured", [
    (0.002, 1 / 30, True),   # clean and dense: the estimate on the measured noise
    (0.03, 1 / 30, False),   # an estimated pose's 3 cm: the gates' estimate
    (0.002, 0.07, False),    # DINO's 15 Hz: the gates' estimate
])
def test_the_feedforward_takes_the_measured_noise_estimate_only_on_clean_dense_reports(
        noise, period_s, measured):
    """Both estimates fed the same circling car; the measured-noise one follows the turn:
    its velocity lies nearer the car's (0.02 m/s off against the gates' 0.1)."""
    _, _, follower = _make()
    track = _Track(TargetFilter())
    for m in _circling_reports(noise):
        if not track.filter.initialized:
            track.filter.initialize(m, velocity=np.array([0.0, 3.0]))
        else:
            track.filter.update(m)
            follower._update_ff_filter(track, m, complete=True)
        follower._note_noise(track, m)
    for _ in range(10):
        follower._frame_intervals.append(period_s)
    calm = track.filter.peek(10.0)
    used = follower._feedforward_from(track, calm, predicted=False)
    assert (used is not calm) is measured
    assert follower._feedforward_from(track, calm, predicted=True) is calm
    if measured:
        a = 1.5 * 10.0
        truth = 3.0 * np.array([-math.sin(a), math.cos(a)])
        assert np.linalg.norm(used.velocity - truth) < \
            0.5 * np.linalg.norm(calm.velocity - truth)


class JitteringLookalike(ProjectingPerception):
    """Reports one parked look-alike with its centroid off by `jitter_m` (uniform, seeded)
    on every frame, as an estimated pose casts it."""

    def __init__(self, vehicle: KinematicVehicle, jitter_m: float) -> None:
        super().__init__(vehicle)
        self.place = np.array([1.0, 0.6, 0.0])
        self.jitter_m = jitter_m
        self.rng = np.random.default_rng(0)

    def process(self, frame: Frame, prior=None) -> FakeResult:
        if self.lookalikes:
            self.lookalikes = [self.place + np.append(
                self.rng.uniform(-self.jitter_m, self.jitter_m, 2), 0.0)]
        return super().process(frame, prior)


def _zone_after(jitter_m: float) -> tuple[float, float, float, JitteringLookalike]:
    """The look-alike's avoid zone (u, v, radius) after 1 s of its jittering reports."""
    vehicle = KinematicVehicle()
    perception = JitteringLookalike(vehicle, jitter_m)
    follower = Follower(vehicle, perception, ServoConfig(kp=1.2, max_speed_mps=3.0),
                        altitude_m=4.0)
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    perception.lookalikes = [perception.place]
    _run(follower, vehicle, perception, 1.0)
    (u, v, r), = perception.priors[-1].avoid_px
    return u, v, r, perception


@pytest.mark.parametrize("jitter_m", [0.0, 0.08])
def test_a_small_lookalikes_zone_covers_its_jittering_reports(jitter_m):
    """A brick parked by a tunnel at dusk, its centroid jumping 5 px under an estimated
    pose: its zone, capped at its own size, was 4 px across, and the brick was reported
    for the car coming out beside it. The zone is at least the look-alike gate's floor
    (gate_min_m, 0.3 m), as far as the two would not overlap (half their sizes together:
    5 px squares here, 0.19 m each; the zone was 2.7 px)."""
    u, v, r, perception = _zone_after(jitter_m)
    pu, pv = perception._pixel(perception.place)
    ppm = K.fy / 4.0  # pixels per metre on the ground 4 m below
    assert math.hypot(u - pu, v - pv) <= 0.1 * ppm
    assert r >= 0.18 * ppm
    prior = perception.priors[-1]
    assert prior.avoided((u + 0.15 * ppm, v)) and not prior.avoided(
        perception._pixel(perception.target))


@pytest.mark.parametrize("place,zone_m", [
    ((1.0, 0.0), 0.28),  # clear of the target: gate_min_m, up to half the two's sizes
    ((0.3, 0.0), 0.08),  # by the target's prediction: half its own size
    ((0.0, 0.0), 0.08),
])
def test_a_lookalikes_zone_grows_only_clear_of_the_targets_prediction(place, zone_m):
    """Grown where the target is predicted, a drone recorded as its own look-alike was
    avoided (`drone_up_down` under paper_dino seed 2: 0.48 -> 1.44 m)."""
    _, _, follower = _make()
    brick = _Lookalike(TargetFilter(), size_m=0.16, last_seen=0.0, sure=True)
    assert follower._zone_m(brick, np.array(place), 0.0, np.zeros(2), 0.4) == \
        pytest.approx(zone_m)


class ConvoyTwin(ProjectingPerception):
    """A twin `gap_m` behind the target at its speed, reported until `under_s` (it goes
    under a tunnel); over its last 0.3 s its reports run ahead at 4 m/s^2, as the centroid
    of a sliver does."""

    def __init__(self, vehicle: KinematicVehicle, gap_m: float, under_s: float) -> None:
        super().__init__(vehicle)
        self.gap_m, self.under_s = gap_m, under_s
        self.zones: list[tuple[float, bool]] = []  # (time, the target's pixel avoided)

    def process(self, frame: Frame, prior=None) -> FakeResult:
        t = frame.timestamp
        ahead = 2.0 * max(t - (self.under_s - 0.3), 0.0) ** 2
        twin = self.target + np.array([ahead - self.gap_m, 0.0, 0.0])
        self.lookalikes = [twin] if t < self.under_s else []
        if prior is not None and prior.avoid_px:
            self.zones.append((t, prior.avoided(self._pixel(self.target))))
        return super().process(frame, prior)


def test_a_lookalike_unseen_is_held_not_run_away():
    """A twin in convoy 3 m behind the car goes under a tunnel; its last reports ran
    ahead (a sliver's centroid), and its estimate's acceleration, extrapolated, brought
    its avoided zone onto the car 2 s later (`twin_convoy` with the car given as an
    example image: the car's reports refused, the car lost, 55 false-lock frames). Unseen
    for two whole-frame looks' time, it is held where it was last seen."""
    vehicle = KinematicVehicle()
    perception = ConvoyTwin(vehicle, gap_m=3.0, under_s=9.0)
    follower = Follower(vehicle, perception, ServoConfig(kp=1.2, max_speed_mps=3.0),
                        altitude_m=4.0)
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    _run(follower, vehicle, perception, 6.0, target_velocity=(1.0, 0.0))
    later = [avoided for t, avoided in perception.zones if t > 9.0]
    assert len(later) > 30 and not any(later)  # avoided while seen, never on the car
    (twin,) = follower._lookalikes  # remembered, held where last seen, not on the car
    assert twin.filter.hidden
    gap = perception.target[:2] - twin.filter.peek(vehicle.time).position
    assert np.linalg.norm(gap) > 2.0
