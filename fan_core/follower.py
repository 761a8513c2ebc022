"""The follower: frames in, velocity commands out, through the perception pipeline.

States (see `FollowerState`):

    IDLE --start()--> TAKEOFF --vehicle holds at altitude--> ACQUIRE
    ACQUIRE --target detected--> FOLLOW --target lost--> LOST --re-detected--> FOLLOW
    any airborne state --finish()--> LANDING --touchdown--> DONE
    any state --vehicle FAILSAFE--> FAILSAFE (the follower stops commanding)

While the target is not tracked (ACQUIRE, LOST) the vehicle hovers at the follow
altitude: a zero-velocity setpoint, not a mode change, so PX4 stays in OFFBOARD and
following resumes in the very frame the target is found again. A frame in which the
tracker misses the target but has not yet declared it lost (perception state still
TRACKING) repeats the last command instead: one missed frame is no reason to brake.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Protocol

import numpy as np

from fan_core.config import ServoConfig
from fan_core.control.servo import CameraMount, Servo, ground_offset
from fan_core.perception.pipeline import PerceptionState
from fan_core.types import Detections, FlightMode, FloatArray, Frame, VehicleState, VelocityCommand
from fan_core.vehicle.base import Vehicle


class FollowerState(str, Enum):
    IDLE = "idle"
    TAKEOFF = "takeoff"
    ACQUIRE = "acquire"
    FOLLOW = "follow"
    LOST = "lost"
    LANDING = "landing"
    DONE = "done"
    FAILSAFE = "failsafe"


class PerceptionStep(Protocol):
    """What the follower needs of one perception result (fan_core.perception.pipeline)."""

    target: Detections
    state: PerceptionState


class Perception(Protocol):
    def process(self, frame: Frame) -> PerceptionStep: ...


@dataclass(frozen=True)
class FollowerStep:
    """What the follower did with one frame, for logging and metrics."""

    timestamp: float
    state: FollowerState
    perception: PerceptionStep | None
    target_pixel: tuple[float, float] | None
    error: FloatArray | None  # world xy, target minus vehicle (m)
    command: VelocityCommand | None


class Follower:
    """Drives a `Vehicle` from the target pixel that perception reports in each frame.

    `perception` may be set after take-off: queries are usually encoded on a frame taken
    at the follow altitude.
    """

    def __init__(
        self,
        vehicle: Vehicle,
        perception: Perception | None,
        servo: ServoConfig,
        altitude_m: float,
        mount: CameraMount | None = None,
        altitude_gain: float = 1.0,
    ) -> None:
        self.vehicle = vehicle
        self.perception = perception
        self.servo_config = servo
        self.servo = Servo(servo)
        self.altitude_m = altitude_m
        self.mount = mount or CameraMount.downward()
        self.altitude_gain = altitude_gain
        self.state = FollowerState.IDLE
        self._yaw: float | None = None
        self._hold_z = altitude_m
        self._last_xy = np.zeros(2)

    # -- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        """Ask the vehicle to take off to the follow altitude."""
        self.vehicle.takeoff(self.altitude_m)
        self.state = FollowerState.TAKEOFF

    def finish(self) -> None:
        """Stop following and land."""
        if self.state not in (FollowerState.DONE, FollowerState.FAILSAFE):
            self.vehicle.land()
            self.state = FollowerState.LANDING

    def poll(self) -> FollowerState:
        """Advance the states that depend on the vehicle alone (take-off, landing, failsafe)."""
        vs = self.vehicle.state()
        if vs.mode is FlightMode.FAILSAFE:
            self.state = FollowerState.FAILSAFE
        elif self.state is FollowerState.TAKEOFF and self._reached_altitude(vs):
            # Hold the altitude and heading the vehicle reached: its own notion of
            # "altitude_m above the take-off point" (local frames differ in their origin).
            self._yaw = vs.yaw
            self._hold_z = float(vs.position[2])
            self.state = FollowerState.ACQUIRE
        elif self.state is FollowerState.LANDING and vs.mode in (
            FlightMode.LANDED, FlightMode.DISARMED
        ):
            self.state = FollowerState.DONE
        return self.state

    @property
    def airborne_and_ready(self) -> bool:
        return self.state in (FollowerState.ACQUIRE, FollowerState.FOLLOW, FollowerState.LOST)

    # -- per frame ---------------------------------------------------------------------
    def on_frame(self, frame: Frame) -> FollowerStep:
        """Run perception on `frame` and command the vehicle accordingly."""
        self.poll()
        if not self.airborne_and_ready:
            return FollowerStep(frame.timestamp, self.state, None, None, None, None)
        if self.perception is None:
            raise RuntimeError("Follower.on_frame: no perception pipeline is set; set "
                               "`follower.perception` once the queries are encoded")
        vs = self.vehicle.state()
        result = self.perception.process(frame)
        target: Detections = result.target
        pixel = _mask_centroid(target) if len(target) else None
        error = self._error(frame, vs, pixel) if pixel is not None else None
        if error is not None:
            self.state = FollowerState.FOLLOW
            xy = self.servo.update(error, frame.timestamp)
        elif self.state is FollowerState.FOLLOW and result.state is PerceptionState.TRACKING:
            xy = self._last_xy  # a missed frame: the tracker still has the target
        else:
            if self.state is FollowerState.FOLLOW:
                self.state = FollowerState.LOST
            self.servo.pause(frame.timestamp)
            xy = np.zeros(2)
        self._last_xy = xy
        command = self._command(frame.timestamp, vs, xy)
        self.vehicle.send_velocity(command)
        return FollowerStep(frame.timestamp, self.state, result, pixel, error, command)

    # -- helpers -----------------------------------------------------------------------
    def _reached_altitude(self, vs: VehicleState) -> bool:
        # The vehicle decides when its take-off is complete: it then holds (mode HOLD).
        return vs.mode is FlightMode.HOLD

    def _error(
        self, frame: Frame, vs: VehicleState, pixel: tuple[float, float]
    ) -> FloatArray | None:
        """Target minus vehicle in world xy (m), tilt-corrected through the camera pose."""
        pose = frame.camera_pose or self.mount.camera_pose(vs.position, vs.quaternion)
        offset = ground_offset(pixel, frame.intrinsics, pose, self.servo_config.target_height_m)
        if offset is None:
            return None
        # The offset is from the camera; the vehicle's centre may sit beside it.
        return offset + (pose.position[:2] - vs.position[:2])

    def _command(self, timestamp: float, vs: VehicleState, xy: FloatArray) -> VelocityCommand:
        vz = self.altitude_gain * (self._hold_z - float(vs.position[2]))
        vz = float(np.clip(vz, -1.0, 1.0))
        return VelocityCommand(timestamp=timestamp, velocity=np.array([xy[0], xy[1], vz]),
                               yaw=self._yaw)


def _mask_centroid(target: Detections) -> tuple[float, float]:
    """Centroid of the first detection's mask; its box centre if the mask is empty."""
    ys, xs = np.nonzero(target.masks[0])
    if len(xs):
        return float(xs.mean()) + 0.5, float(ys.mean()) + 0.5
    x0, y0, x1, y1 = target.boxes[0]
    return 0.5 * (x0 + x1), 0.5 * (y0 + y1)
