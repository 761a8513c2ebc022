"""The follower state machine and its closed loop, on a kinematic vehicle and a fake camera."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from fan_core.config import ServoConfig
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


class ProjectingPerception:
    """Reports the true target as a small square mask, unless `hidden` says otherwise."""

    def __init__(self, vehicle: KinematicVehicle) -> None:
        self.vehicle = vehicle
        self.target = np.zeros(3)
        self.hidden = False

    def process(self, frame: Frame) -> FakeResult:
        empty = Detections.empty(K.height, K.width, ("target",))
        pose = CameraMount.downward().camera_pose(self.vehicle.position, np.array([1.0, 0, 0, 0]))
        p_cam = pose.rotation().T @ (self.target - pose.position)
        u, v = K.project(p_cam[None])[0]
        if self.hidden or not (2 <= u < K.width - 2 and 2 <= v < K.height - 2):
            return FakeResult(empty, PerceptionState.LOST)
        mask = np.zeros((1, K.height, K.width), bool)
        mask[0, int(v) - 2:int(v) + 3, int(u) - 2:int(u) + 3] = True
        return FakeResult(Detections.from_masks(mask, np.array([0.9]), np.array([0]),
                                                ("target",)))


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


def _make(kind="p"):
    vehicle = KinematicVehicle()
    perception = ProjectingPerception(vehicle)
    servo = ServoConfig(kind=kind, kp=1.2, ki=0.4 if kind == "pid" else 0.0, integral_limit=4.0,
                        filter_cutoff_hz=3.0, max_speed_mps=3.0)
    return vehicle, perception, Follower(vehicle, perception, servo, altitude_m=4.0)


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


@pytest.mark.parametrize("kind", ["p", "pid"])
def test_follows_moving_target(kind):
    vehicle, perception, follower = _make(kind)
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    _run(follower, vehicle, perception, 10.0, target_velocity=(1.0, 0.0))
    lag = perception.target[0] - vehicle.position[0]
    # P lags by about v / kp; the integral of PID takes most of that lag away.
    if kind == "p":
        assert 0.5 < lag < 1.1
    else:
        assert abs(lag) < 0.3


def test_hovers_while_lost_and_resumes():
    vehicle, perception, follower = _make()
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


def test_missed_frame_while_tracking_repeats_the_last_command():
    vehicle, perception, follower = _make()
    follower.start()
    _run(follower, vehicle, perception, 6.0)
    _run(follower, vehicle, perception, 2.0, target_velocity=(1.0, 0.0))
    before = vehicle.commands[-1].velocity.copy()
    assert before[0] > 0.3
    blank = np.zeros((K.height, K.width, 3), np.uint8)
    original = perception.process
    perception.process = lambda frame: FakeResult(  # type: ignore[method-assign]
        Detections.empty(K.height, K.width, ("target",)), PerceptionState.TRACKING)
    step = follower.on_frame(Frame(blank, vehicle.time + 0.03, K))
    assert step.state is FollowerState.FOLLOW
    np.testing.assert_allclose(step.command.velocity[:2], before[:2])
    perception.process = original  # type: ignore[method-assign]
