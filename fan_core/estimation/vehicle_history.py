"""The vehicle's recent states, keyed by time: the pose at a frame's capture time.

A frame is taken at its timestamp, but the follower reads the vehicle's state when
perception starts on it (a frame period later at most, behind a latest-frame reader)
and that state is itself a telemetry sample some tens of milliseconds old. Casting the
target's pixel with the wrong moment's attitude moves its ground point by the attitude
change times the altitude (1 degree at 4 m: 7 cm), and while the vehicle tilts to
accelerate that error follows the vehicle's own motion: the target estimate's velocity
then carries the vehicle's manoeuvre, which the feedforward feeds back.

`VehicleHistory` keeps the states the follower read (and every telemetry sample the
adapter kept in between, `Vehicle.states_since`) over the last `span_s` and answers
`at(t)`: between two samples, position and velocity linearly and the attitude by slerp;
after the newest, extrapolated by at most `max_extrapolation_s` (position along the
velocity, attitude at the angular rate of the last two samples); before the oldest, the
oldest.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace

import numpy as np

from fan_core.geometry import quat_canonical, quat_conjugate, quat_multiply
from fan_core.types import FloatArray, VehicleState

_MIN_DT = 1e-6


class VehicleHistory:
    def __init__(self, span_s: float = 1.0, max_extrapolation_s: float = 0.1) -> None:
        if span_s <= 0 or max_extrapolation_s < 0:
            raise ValueError(f"VehicleHistory: span_s must be > 0 and max_extrapolation_s "
                             f">= 0, got {span_s} and {max_extrapolation_s}")
        self.span_s = span_s
        self.max_extrapolation_s = max_extrapolation_s
        self._states: deque[VehicleState] = deque()

    def __len__(self) -> int:
        return len(self._states)

    @property
    def newest_time(self) -> float:
        """The newest sample's time (-inf while empty)."""
        return self._states[-1].timestamp if self._states else -math.inf

    def add(self, state: VehicleState) -> None:
        """Keep `state` (a sample not newer than the newest kept one is ignored: the same
        telemetry read twice)."""
        states = self._states
        if states and state.timestamp <= states[-1].timestamp + _MIN_DT:
            return
        states.append(state)
        while len(states) > 2 and states[1].timestamp < state.timestamp - self.span_s:
            states.popleft()

    def at(self, t: float) -> VehicleState | None:
        """The vehicle's state at time `t` (None before any sample), stamped `t`."""
        states = self._states
        if not states:
            return None
        if t <= states[0].timestamp:
            return states[0]
        last = states[-1]
        if t >= last.timestamp:
            return self._extrapolate(t)
        i = len(states) - 1  # newest pair first: a capture time is recent
        while states[i - 1].timestamp > t:
            i -= 1
        return _interpolate(states[i - 1], states[i], t)

    def _extrapolate(self, t: float) -> VehicleState:
        last = self._states[-1]
        dt = min(t - last.timestamp, self.max_extrapolation_s)
        if dt <= _MIN_DT:
            return last
        quat = last.quaternion
        if len(self._states) >= 2:
            prev = self._states[-2]
            span = last.timestamp - prev.timestamp
            rate = _rotation_vector(quat_multiply(quat_conjugate(prev.quaternion),
                                                  last.quaternion)) / span
            quat = quat_canonical(quat_multiply(last.quaternion, _quat_exp(rate * dt)))
        return replace(last, timestamp=last.timestamp + dt,
                       position=last.position + last.velocity * dt, quaternion=quat)


def _interpolate(a: VehicleState, b: VehicleState, t: float) -> VehicleState:
    s = (t - a.timestamp) / max(b.timestamp - a.timestamp, _MIN_DT)
    delta = _rotation_vector(quat_multiply(quat_conjugate(a.quaternion), b.quaternion))
    quat = quat_canonical(quat_multiply(a.quaternion, _quat_exp(s * delta)))
    return replace(b, timestamp=t, position=a.position + s * (b.position - a.position),
                   velocity=a.velocity + s * (b.velocity - a.velocity), quaternion=quat)


def _rotation_vector(q: FloatArray) -> FloatArray:
    """Axis times angle (rad) of a unit quaternion, the short way round."""
    q = quat_canonical(q)
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return 2.0 * q[1:]
    return (2.0 * math.atan2(s, float(q[0])) / s) * q[1:]


def _quat_exp(v: FloatArray) -> FloatArray:
    """The unit quaternion of rotation vector `v` (rad)."""
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.array([1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2]])
    axis = v / angle
    return np.concatenate(([math.cos(0.5 * angle)], math.sin(0.5 * angle) * axis))


class ClockMap:
    """Frame times onto the vehicle's clock. In simulation both are simulated time;
    PX4's states carry its boot time (4 s ahead of the world's in lockstep), a live
    camera its own clock. When the vehicle's newest state and the frame differ by more
    than `same_within_s`, the clocks are taken to differ by the largest difference seen
    over the last `window` frames (the freshest state: the least telemetry age), which
    puts the frame at most one telemetry period and the processing delay late; else they
    are one clock (offset 0)."""

    def __init__(self, same_within_s: float = 0.5, window: int = 30) -> None:
        self.same_within_s = same_within_s
        self._gaps: deque[float] = deque(maxlen=window)
        self.offset_s = 0.0

    def observe(self, frame_time: float, vehicle_time: float) -> None:
        self._gaps.append(vehicle_time - frame_time)
        gap = max(self._gaps)
        self.offset_s = gap if abs(gap) > self.same_within_s else 0.0

    def to_vehicle(self, frame_time: float) -> float:
        return frame_time + self.offset_s

