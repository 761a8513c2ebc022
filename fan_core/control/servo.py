"""Visual servoing for a downward camera: target pixel -> horizontal velocity.

The paper servos on the raw pixel error at fixed altitude and yaw. A rigidly mounted
camera tilts with the vehicle, so the raw pixel error mixes the target's offset with
the vehicle's own roll and pitch (a 5 degree pitch at 4 m moves the image by 0.35 m).
We therefore cast the ray through the target pixel with the camera's full attitude,
intersect it with the target's plane, and servo on that metric ground offset. Gains
are then in 1/s and do not depend on altitude or focal length.

A P (or PID) term on the offset alone lags a moving target by v / kp. With
`feedforward`, the target's estimated velocity (fan_core.estimation) is added to the
command, so a target at constant speed is followed without lag and the P / PID term
only corrects what the estimate misses. `turn_feedforward` leads that velocity by the
vehicle's lag: along the target's acceleration, and, in a turn, around it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from fan_core.config import ServoConfig
from fan_core.control.mount import Gimbal
from fan_core.types import CameraIntrinsics, FloatArray, Pose, matrix_to_quat, quat_to_matrix


def ground_offset(
    pixel: tuple[float, float],
    intrinsics: CameraIntrinsics,
    camera_pose: Pose,
    plane_height: float = 0.0,
) -> FloatArray | None:
    """World xy offset from the camera to where the pixel's ray meets z = plane_height.

    Tilt-corrected: uses the camera's full rotation. None when the ray does not reach
    the plane (pointing at or above the horizon, or the camera is below the plane).
    """
    ray = camera_pose.rotation() @ intrinsics.ray(*pixel)
    depth = plane_height - float(camera_pose.position[2])
    if ray[2] >= -1e-6 or depth >= 0.0:
        return None
    scale = depth / ray[2]
    return scale * ray[:2]


def ground_offset_untilted(
    pixel: tuple[float, float], intrinsics: CameraIntrinsics, yaw: float, height: float
) -> FloatArray:
    """The paper's approximation: pixel error scaled by height, rotated by yaw only.

    Assumes a level vehicle and the downward mount of `CameraMount.downward`; kept to
    measure what tilt correction buys.
    """
    x_img = (pixel[0] - intrinsics.cx) / intrinsics.fx * height  # image right
    y_img = (pixel[1] - intrinsics.cy) / intrinsics.fy * height  # image down
    # Image right = body -y (right), image down = body -x (backwards); body -> world by yaw.
    bx, by = -y_img, -x_img
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * bx - s * by, s * bx + c * by])


@dataclass(frozen=True)
class CameraMount:
    """Rotation of the camera (OpenCV axes) in the body frame (FLU), and its offset; with
    a `gimbal`, the camera sits on a stabilised roll / pitch gimbal (fan_core.control.mount)
    and `rotation` is its mount on the gimbal's output."""

    rotation: FloatArray
    offset: FloatArray
    gimbal: Gimbal | None = None

    @classmethod
    def downward(cls, offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 gimbal: Gimbal | None = None) -> CameraMount:
        """Looking straight down, image top towards the vehicle's nose.

        Camera x (image right) = body -y, camera y (image down) = body -x,
        camera z (optical axis) = body -z.
        """
        rot = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
        return cls(rotation=rot, offset=np.asarray(offset, dtype=float), gimbal=gimbal)

    def rotation_in_body(self, quaternion: FloatArray,
                         angles: tuple[float, float] | None = None) -> FloatArray:
        """The camera's rotation in the body frame: fixed, or on the gimbal at joint
        `angles` (rad; default: where the joints settle for this body attitude, the
        gimbal's own report on hardware)."""
        if self.gimbal is None:
            return self.rotation
        joints = self.gimbal.command(quaternion) if angles is None else angles
        return self.gimbal.rotation(joints) @ self.rotation

    def camera_pose(self, position: FloatArray, quaternion: FloatArray,
                    angles: tuple[float, float] | None = None) -> Pose:
        """World pose of the camera for a body at `position` with attitude `quaternion`
        (and gimbal joint `angles`, see `rotation_in_body`)."""
        r_wb = quat_to_matrix(quaternion)
        r_wc = r_wb @ self.rotation_in_body(quaternion, angles)
        return Pose(position=position + r_wb @ self.offset, quaternion=matrix_to_quat(r_wc))


_TURN_MIN_SPEED_MPS = 1.0  # below this the turn rate fades out (noise over a slow speed)
_TURN_MAX_RAD = 1.0  # a noisy acceleration never turns the feedforward further


def turn_feedforward(velocity: FloatArray, acceleration: FloatArray, lead_s: float,
                     turn_s: float) -> FloatArray:
    """The target's velocity as the vehicle should be commanded it, world xy (m/s):
    `velocity + lead_s x acceleration`, of which up to `turn_s` of the lead across the
    path is taken as a turn, by the target's turn rate x `turn_s`.

    The straight lead makes up the vehicle's velocity lag along a start or a brake. In a
    turn it is not enough: the target keeps turning while the command waits and the
    vehicle responds, and the estimate's acceleration itself lags the turn, so the
    vehicle turns late and swings wide (0.6 m outside a 1.5 m corner at 2.5 m/s). A turn
    at a constant rate omega = (v x a) / |v|^2 carries the velocity round by omega x
    turn_s in turn_s: the lead along the curved path, where the straight lead cuts the
    chord and overshoots the speed (|v + lead a| > |v|); in a gentle turn the two agree
    to first order. Below _TURN_MIN_SPEED_MPS the
    rate is scaled down with the speed, so a target at rest is not turned by noise.
    """
    v = np.asarray(velocity, dtype=float)
    a = np.asarray(acceleration, dtype=float)
    if turn_s <= 0.0:
        return v + lead_s * a
    speed2 = max(float(v @ v), _TURN_MIN_SPEED_MPS ** 2)
    rate = float(v[0] * a[1] - v[1] * a[0]) / speed2
    # The turn takes over turn_s of the lead across the path: in a gentle turn the
    # command is the straight lead's (v + lead a to first order), in a tight one the
    # speed is not overshot.
    normal = rate * np.array([-v[1], v[0]])  # the acceleration's part across the path
    led = v + lead_s * a - min(turn_s, lead_s) * normal
    angle = float(np.clip(rate * turn_s, -_TURN_MAX_RAD, _TURN_MAX_RAD))
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * led[0] - s * led[1], s * led[0] + c * led[1]])


class LowPassFilter:
    """First-order low-pass on a vector, driven by the timestamps of its inputs."""

    def __init__(self, cutoff_hz: float) -> None:
        if cutoff_hz <= 0:
            raise ValueError(f"LowPassFilter: cutoff_hz must be > 0, got {cutoff_hz}")
        self.tau = 1.0 / (2.0 * math.pi * cutoff_hz)
        self._value: FloatArray | None = None
        self._time: float | None = None

    def reset(self, value: FloatArray | None = None, timestamp: float | None = None) -> None:
        self._value = None if value is None else np.array(value, dtype=float)
        self._time = timestamp

    def update(self, value: FloatArray, timestamp: float) -> FloatArray:
        value = np.asarray(value, dtype=float)
        if self._value is None or self._time is None:
            self._value, self._time = value.copy(), timestamp
            return self._value.copy()
        dt = max(timestamp - self._time, 0.0)
        alpha = dt / (self.tau + dt) if dt > 0 else 0.0
        self._value = self._value + alpha * (value - self._value)
        self._time = timestamp
        return self._value.copy()


def lagged_step(position: FloatArray, velocity: FloatArray, command: FloatArray,
                dt: float, time_constant_s: float) -> tuple[FloatArray, FloatArray]:
    """The vehicle `dt` later, its velocity loop a first-order lag of `time_constant_s`
    towards `command`: (position, velocity), world xy."""
    velocity = velocity + (command - velocity) * min(dt / time_constant_s, 1.0)
    return position + velocity * dt, velocity


@dataclass(frozen=True)
class Rollout:
    """The servo rolled out (`Servo.rollout`), one row a step: `commands` given at its
    end (world xy m/s: a plan's knots), the vehicle's `positions` and `velocities` then."""

    commands: FloatArray
    positions: FloatArray
    velocities: FloatArray


# (command, vehicle_xy, vehicle_velocity, target_xy) -> command: a limit along a plan.
PlanLimit = Callable[[FloatArray, FloatArray, FloatArray, FloatArray], FloatArray]


class Servo:
    """P or PID on the metric ground offset (plus the target's velocity as feedforward),
    then low-pass, a speed clamp, a slew limit and an optional limit of the caller's
    (the tilt budget, fan_core.control.view).

    The derivative acts on the measured error (no kick when the target is reacquired
    far away); the integral is clamped (anti-windup), frozen while a limit (speed, slew,
    tilt budget) holds the command back, and frozen while the target is lost, so the
    learned target velocity is there again on reacquisition. With feedforward the
    integral has only the residual to learn, so it learns errors within integral_band_m
    only: an approach or a catch-up is a transient, not an offset.
    """

    def __init__(self, config: ServoConfig) -> None:
        self.config = config
        self._filter = LowPassFilter(config.filter_cutoff_hz)
        self._integral = np.zeros(2)
        self._last_error: FloatArray | None = None
        self._last_time: float | None = None
        self._output = np.zeros(2)
        self._output_time: float | None = None
        self.limited = False  # the caller's limit (the tilt budget) held the last command back

    @property
    def integral(self) -> FloatArray:
        return self._integral.copy()

    def reset(self) -> None:
        self._filter.reset()
        self._integral = np.zeros(2)
        self._last_error, self._last_time = None, None
        self._output, self._output_time = np.zeros(2), None

    def pause(self, timestamp: float) -> None:
        """Target lost: forget the derivative history, let the output decay to zero."""
        self._last_error, self._last_time = None, None
        self._filter.reset(np.zeros(2), timestamp)
        self._output, self._output_time = np.zeros(2), timestamp

    def update(self, error: FloatArray, timestamp: float,
               feedforward: FloatArray | None = None,
               limit: Callable[[FloatArray], FloatArray] | None = None) -> FloatArray:
        """Velocity (world xy, m/s) that drives `error` (target minus vehicle, m) to zero.

        feedforward: the target's velocity (world xy, m/s), added when the config's
        `feedforward` is on. limit: applied to the command last (after the slew limit),
        and what it returns is what the servo remembers as its output."""
        cfg = self.config
        error = np.asarray(error, dtype=float)
        command = cfg.kp * error
        if cfg.feedforward and feedforward is not None:
            command = command + np.asarray(feedforward, dtype=float)
        before = self._integral
        if cfg.kind == "pid":
            dt = 0.0 if self._last_time is None else max(timestamp - self._last_time, 0.0)
            if dt > 0 and self._last_error is not None:
                if not (cfg.feedforward and feedforward is not None) or \
                        float(np.linalg.norm(error)) <= cfg.integral_band_m:
                    self._integral = _clamp_norm(self._integral + error * dt, cfg.integral_limit)
                command = command + cfg.kd * (error - self._last_error) / dt
            command = command + cfg.ki * self._integral
        self._last_error, self._last_time = error, timestamp
        wanted = self._filter.update(command, timestamp)
        command = _clamp_norm(wanted, cfg.max_speed_mps)
        command = self._slew(command, timestamp)
        before_limit = command
        if limit is not None:
            command = limit(command)
        self.limited = limit is not None and \
            float(np.linalg.norm(command - before_limit)) > _SATURATED_MPS
        if float(np.linalg.norm(command - wanted)) > _SATURATED_MPS:
            # Anti-windup by clamping: while a limit holds the command back, the error
            # is the limit's doing, not a steady offset for the integral to learn.
            self._integral = before
        self._output, self._output_time = command, timestamp
        return command

    def plan(self, vehicle_xy: FloatArray, vehicle_velocity: FloatArray,
             command: FloatArray, targets: Sequence[tuple[FloatArray, FloatArray | None]],
             step_s: float, limit: PlanLimit | None = None) -> FloatArray:
        """The commands to come, one every `step_s` after the one just given: the
        commands of `rollout`. (n, 2) world xy, m/s."""
        return self.rollout(vehicle_xy, vehicle_velocity, command, targets, step_s,
                            limit).commands

    def rollout(self, vehicle_xy: FloatArray, vehicle_velocity: FloatArray,
                command: FloatArray, targets: Sequence[tuple[FloatArray, FloatArray | None]],
                step_s: float, limit: PlanLimit | None = None) -> Rollout:
        """The servo rolled out along the target's predicted positions and feedforwards
        (`targets`, one every `step_s`) after the command just given (`command`, with the
        vehicle then at `vehicle_xy`, flying at `vehicle_velocity`), the vehicle reaching
        each command with its velocity loop's lag (`velocity_time_constant_s`).

        P (and the integral PID has learnt; the derivative of a prediction adds nothing),
        with the speed clamp, the slew limit and `limit(command, vehicle_xy,
        vehicle_velocity, target_xy)` (the tilt budget, on the rolled-out vehicle); not
        the low-pass (a plan is smooth)."""
        cfg = self.config
        here = np.asarray(vehicle_xy, dtype=float)[:2].copy()
        flying = np.asarray(vehicle_velocity, dtype=float)[:2].copy()
        v = np.asarray(command, dtype=float)[:2].copy()
        bias = cfg.ki * self._integral if cfg.kind == "pid" else np.zeros(2)
        n = len(targets)
        knots, positions, velocities = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2))
        for i, (position, feedforward) in enumerate(targets):
            here, flying = lagged_step(here, flying, v, step_s, cfg.velocity_time_constant_s)
            positions[i], velocities[i] = here, flying
            wanted = cfg.kp * (np.asarray(position, dtype=float) - here) + bias
            if cfg.feedforward and feedforward is not None:
                wanted = wanted + np.asarray(feedforward, dtype=float)
            wanted = _clamp_norm(wanted, cfg.max_speed_mps)
            v = v + _clamp_norm(wanted - v, cfg.max_accel_mps2 * step_s)
            if limit is not None:
                v = limit(v, here, flying, np.asarray(position, dtype=float))
            knots[i] = v
        return Rollout(knots, positions, velocities)

    def _slew(self, command: FloatArray, timestamp: float) -> FloatArray:
        """Limit the change of the output to max_accel_mps2 (from rest on the first call)."""
        if self._output_time is None:
            return command
        dt = max(timestamp - self._output_time, 0.0)
        step = _clamp_norm(command - self._output, self.config.max_accel_mps2 * dt)
        return self._output + step


_SATURATED_MPS = 0.05  # command held back by more than this: a limit is active


def _clamp_norm(v: FloatArray, limit: float) -> FloatArray:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v
