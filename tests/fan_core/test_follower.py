"""The follower state machine and its closed loop, on a kinematic vehicle and a fake camera."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from fan_core.config import ServoConfig, TrackingConfig
from fan_core.control.servo import CameraMount
from fan_core.follower import Follower, FollowerState
from fan_core.perception.pipeline import PerceptionState
from fan_core.types import CameraIntrinsics, Detections, FlightMode, Frame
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


class ProjectingPerception:
    """Reports the true target as a small square mask, unless `hidden` says otherwise."""

    def __init__(self, vehicle: KinematicVehicle) -> None:
        self.vehicle = vehicle
        self.target = np.zeros(3)
        self.hidden = False

    def drop(self) -> None:
        pass

    def process(self, frame: Frame, prior=None) -> FakeResult:
        empty = Detections.empty(K.height, K.width, ("target",))
        pose = CameraMount.downward().camera_pose(self.vehicle.position, np.array([1.0, 0, 0, 0]))
        p_cam = pose.rotation().T @ (self.target - pose.position)
        u, v = K.project(p_cam[None])[0]
        if self.hidden or not (2 <= u < K.width - 2 and 2 <= v < K.height - 2):
            return FakeResult(empty, PerceptionState.LOST)
        mask = np.zeros((1, K.height, K.width), bool)
        mask[0, int(v) - 2:int(v) + 3, int(u) - 2:int(u) + 3] = True
        # Sub-pixel, as a real mask's centroid over many pixels is.
        return FakeResult(Detections.from_masks(mask, np.array([0.9]), np.array([0]),
                                                ("target",)), centroid=(u, v), size_px=5.0)


def _run(follower: Follower, vehicle: KinematicVehicle, perception: ProjectingPerception,
         duration: float, target_velocity=(0.0, 0.0), hidden=lambda t: False, dt=0.01,
         frame_every=3):
    frame_index, states = 0, []
    image = np.zeros((K.height, K.width, 3), np.uint8)
    for k in range(int(duration / dt)):
        vehicle.step(dt)
        perception.target[:2] += np.asarray(target_velocity) * dt
        if k % frame_every == 0:
            perception.hidden = hidden(vehicle.time)
            step = follower.on_frame(Frame(image, vehicle.time, K, None, frame_index))
            frame_index += 1
            states.append((vehicle.time, step.state))
    return states


def _make(kind="p", feedforward=True, **tracking):
    vehicle = KinematicVehicle()
    perception = ProjectingPerception(vehicle)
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
    # While lost, every command is a hover: zero horizontal velocity.
    lost_cmds = [c for c in vehicle.commands if 7.05 < c.timestamp < 7.95]
    assert lost_cmds and all(np.allclose(c.velocity[:2], 0.0) for c in lost_cmds)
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
