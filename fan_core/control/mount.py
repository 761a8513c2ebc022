"""A stabilised 2-axis (roll / pitch) camera gimbal: its kinematics and its lag.

The gimbal hangs under the body: an outer joint about the body's x axis (roll), an
inner one about the rolled y axis (pitch), then the camera's fixed mount rotation. With
the body's attitude R_wb = Rz(yaw) Ry(pitch) Rx(roll), joint angles (-roll, -pitch) cancel
the tilt exactly: R_wb Rx(-roll) Ry(-pitch) = Rz(yaw), the camera points where a level
body's would. The joints stop at their travel limits (the camera then tilts by the rest)
and follow their command with a first-order lag (time constant), as a gimbal's motor loop
does. `CameraMount` (fan_core.control.servo) carries a `Gimbal`; the same description
serves the simulator (fan_sim.physics aims MuJoCo's camera from it) and the hardware path.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fan_core.types import FloatArray, quat_to_matrix


def rot_x(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def roll_pitch(quaternion: FloatArray) -> tuple[float, float]:
    """Roll and pitch (rad) of a body attitude (w, x, y, z), ZYX Euler angles."""
    r = quat_to_matrix(quaternion)
    pitch = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
    roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
    return roll, pitch


@dataclass(frozen=True)
class Gimbal:
    """Travel limits (rad, symmetric) and the joints' time constant (s; 0 = none)."""

    roll_limit: float = math.radians(30.0)
    pitch_limit: float = math.radians(30.0)
    time_constant_s: float = 0.05

    def __post_init__(self) -> None:
        if not (0.0 <= self.roll_limit <= math.pi / 2 and 0.0 <= self.pitch_limit <= math.pi / 2):
            raise ValueError(f"Gimbal: travel limits must be within 0..90 deg, got roll "
                             f"{math.degrees(self.roll_limit):.1f}, pitch "
                             f"{math.degrees(self.pitch_limit):.1f}")
        if self.time_constant_s < 0.0:
            raise ValueError(f"Gimbal: time_constant_s must be >= 0, got {self.time_constant_s}")

    def command(self, quaternion: FloatArray) -> tuple[float, float]:
        """Joint angles (roll, pitch) in rad that level the camera under a body at this
        attitude, within the travel limits: where the joints settle."""
        roll, pitch = roll_pitch(quaternion)
        return (max(-self.roll_limit, min(self.roll_limit, -roll)),
                max(-self.pitch_limit, min(self.pitch_limit, -pitch)))

    def rotation(self, angles: tuple[float, float]) -> FloatArray:
        """Rotation of the gimbal's output frame in the body frame at joint angles."""
        return rot_x(angles[0]) @ rot_y(angles[1])


class GimbalState:
    """The joints' angles through time: `step` follows the command with the lag."""

    def __init__(self, gimbal: Gimbal, quaternion: FloatArray | None = None) -> None:
        self.gimbal = gimbal
        self.reset(quaternion)

    def reset(self, quaternion: FloatArray | None = None) -> None:
        """Settled on the command for `quaternion` (level: zero)."""
        self.angles = (0.0, 0.0) if quaternion is None else self.gimbal.command(quaternion)

    def step(self, quaternion: FloatArray, dt: float) -> tuple[float, float]:
        """Advance by `dt` (s) under a body at `quaternion`; the new angles."""
        target = self.gimbal.command(quaternion)
        tau = self.gimbal.time_constant_s
        alpha = 1.0 if tau <= 0.0 else 1.0 - math.exp(-dt / tau)
        self.angles = (self.angles[0] + alpha * (target[0] - self.angles[0]),
                       self.angles[1] + alpha * (target[1] - self.angles[1]))
        return self.angles


class GimbalModel:
    """The joints' angles through time, modelled from the body's attitude as telemetry
    reports it: what the follower casts a frame with when the gimbal reports no angles.
    The joints lag the attitude (`Gimbal.time_constant_s`): where they settle is wrong
    by the attitude's rate times the lag, which in a hard manoeuvre moves the target's
    ground point by decimetres.

    `advance(t, attitude_at)` steps the model to `t` (in steps of at most `step_s`, the
    attitude at each step from `attitude_at`, e.g. the vehicle history's interpolation);
    `angles_at(t, attitude_at)` answers for any time: between the steps kept (the last
    `span_s`) linearly, after the last by stepping a copy on."""

    def __init__(self, gimbal: Gimbal, step_s: float = 0.005, span_s: float = 1.0) -> None:
        self.gimbal = gimbal
        self.step_s = step_s
        self.span_s = span_s
        self._state: GimbalState | None = None
        self._time = -math.inf
        self._samples: deque[tuple[float, tuple[float, float]]] = deque()

    def advance(self, t: float, attitude_at: Callable[[float], FloatArray]) -> None:
        if self._state is None:
            self._state = GimbalState(self.gimbal, attitude_at(t))
            self._time = t
            self._samples.append((t, self._state.angles))
            return
        if t <= self._time:
            return
        self._time = _step_to(self._state, self._time, t, self.step_s, attitude_at)
        self._samples.append((t, self._state.angles))
        while len(self._samples) > 2 and self._samples[1][0] < t - self.span_s:
            self._samples.popleft()

    def angles_at(self, t: float, attitude_at: Callable[[float], FloatArray]
                  ) -> tuple[float, float] | None:
        if self._state is None:
            return None
        samples = self._samples
        if t >= self._time:
            ahead = GimbalState(self.gimbal)
            ahead.angles = self._state.angles
            _step_to(ahead, self._time, t, self.step_s, attitude_at)
            return ahead.angles
        if t <= samples[0][0]:
            return samples[0][1]
        i = len(samples) - 1
        while samples[i - 1][0] > t:
            i -= 1
        (t0, a0), (t1, a1) = samples[i - 1], samples[i]
        s = (t - t0) / max(t1 - t0, 1e-9)
        return (a0[0] + s * (a1[0] - a0[0]), a0[1] + s * (a1[1] - a0[1]))


def _step_to(state: GimbalState, start: float, end: float, step_s: float,
             attitude_at: Callable[[float], FloatArray]) -> float:
    """Step `state` from `start` to `end`, the attitude held over each step at its end."""
    n = max(1, math.ceil((end - start) / step_s - 1e-9))
    dt = (end - start) / n
    for k in range(1, n + 1):
        state.step(attitude_at(start + k * dt), dt)
    return end
