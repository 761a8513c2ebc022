"""Setpoint shaping for an autopilot's velocity interface: pure functions, ENU, SI units.

Position hold and climb as a proportional velocity, speed limits, and a soft geofence
around the take-off point. No MAVLink and no state here: the offboard phase machine
(offboard.py) calls these with what it knows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fan_core.types import FloatArray


@dataclass(frozen=True)
class SpeedLimits:
    """m/s and rad/s; every value > 0."""

    max_xy: float
    max_up: float
    max_down: float
    max_yaw_rate: float


@dataclass(frozen=True)
class Geofence:
    """A cylinder around the take-off point: horizontal radius and ceiling (m)."""

    radius: float
    max_altitude: float


def toward(point: FloatArray, position: FloatArray, gain: float) -> FloatArray:
    """Velocity that closes the gap to `point` at `gain` (1/s) per metre of error."""
    return gain * (np.asarray(point, dtype=float) - np.asarray(position, dtype=float))


def climb_toward(point: FloatArray, position: FloatArray, gain: float,
                 climb_speed: float) -> FloatArray:
    """`toward`, with the vertical speed capped at `climb_speed` (take-off)."""
    v = toward(point, position, gain)
    v[2] = float(np.clip(v[2], -climb_speed, climb_speed))
    return v


def clamp_yaw_rate(yaw_rate: float, limits: SpeedLimits) -> float:
    return float(np.clip(yaw_rate, -limits.max_yaw_rate, limits.max_yaw_rate))


def limit_horizontal(velocity: FloatArray, max_xy: float) -> FloatArray:
    v = np.array(velocity, dtype=float)
    horizontal = math.hypot(v[0], v[1])
    if horizontal > max_xy:
        v[:2] *= max_xy / horizontal
    return v


def geofence_velocity(velocity: FloatArray, offset_from_home: FloatArray,
                      fence: Geofence) -> FloatArray:
    """Outside the fence: no velocity that leaves it, plus a push back in (1/s per metre
    outside). Inside: `velocity` unchanged."""
    v = np.array(velocity, dtype=float)
    offset = np.asarray(offset_from_home, dtype=float)
    radius = math.hypot(offset[0], offset[1])
    if radius > fence.radius:
        out = offset[:2] / radius
        v[:2] -= max(float(v[:2] @ out), 0.0) * out + (radius - fence.radius) * out
    if offset[2] > fence.max_altitude:
        v[2] = min(v[2], -(offset[2] - fence.max_altitude))
    return v


def shape_velocity(velocity: FloatArray, position: FloatArray, home: FloatArray | None,
                   limits: SpeedLimits, fence: Geofence) -> FloatArray:
    """The geofence (when the take-off point is known), then the speed limits: what the
    adapter sends, whatever it was asked. The fence's push back is limited too, so a
    vehicle far outside returns at `max_xy`, not faster."""
    v = np.array(velocity, dtype=float)
    if home is not None:
        v = geofence_velocity(v, np.asarray(position, dtype=float) - home, fence)
    v = limit_horizontal(v, limits.max_xy)
    v[2] = float(np.clip(v[2], -limits.max_down, limits.max_up))
    return v
