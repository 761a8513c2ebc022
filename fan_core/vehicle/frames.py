"""ENU/FLU (fan) <-> NED/FRD (PX4, MAVLink) conversions, used only at the MAVLink boundary.

World: ENU (x east, y north, z up) <-> NED (x north, y east, z down).
Body: FLU (x forward, y left, z up) <-> FRD (x forward, y right, z down).
Yaw: ENU 0 = east, counter-clockwise positive; NED 0 = north, clockwise positive.
Quaternions are (w, x, y, z) rotating body vectors into the world frame.
"""

from __future__ import annotations

import numpy as np

from fan_core.types import FloatArray, matrix_to_quat, quat_to_matrix

# Both are symmetric permutations/reflections, so each is its own inverse.
ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_FROM_FRD = np.diag([1.0, -1.0, -1.0])
# Vectors are converted by swapping and negating components, never by a matrix product:
# 0 * nan is nan, so a product would spread one non-finite component to every axis.
_SWAP_XY = [1, 0, 2]
_FLIP_Z = np.array([1.0, 1.0, -1.0])
_FLIP_YZ = np.array([1.0, -1.0, -1.0])


def wrap_pi(angle: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return float((angle + np.pi) % (2.0 * np.pi) - np.pi)


def enu_to_ned(v: FloatArray) -> FloatArray:
    return np.asarray(v, dtype=float)[..., _SWAP_XY] * _FLIP_Z


def ned_to_enu(v: FloatArray) -> FloatArray:
    return np.asarray(v, dtype=float)[..., _SWAP_XY] * _FLIP_Z


def flu_to_frd(v: FloatArray) -> FloatArray:
    return np.asarray(v, dtype=float) * _FLIP_YZ


def frd_to_flu(v: FloatArray) -> FloatArray:
    return np.asarray(v, dtype=float) * _FLIP_YZ


def yaw_enu_to_ned(yaw: float) -> float:
    return wrap_pi(np.pi / 2.0 - yaw)


def yaw_ned_to_enu(yaw: float) -> float:
    return wrap_pi(np.pi / 2.0 - yaw)


def euler_to_quat(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Z-Y-X (yaw, pitch, roll) Euler angles -> quaternion (w, x, y, z), as MAVLink ATTITUDE."""
    cr, sr = np.cos(roll / 2.0), np.sin(roll / 2.0)
    cp, sp = np.cos(pitch / 2.0), np.sin(pitch / 2.0)
    cy, sy = np.cos(yaw / 2.0), np.sin(yaw / 2.0)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def quat_ned_frd_to_enu_flu(q_ned_frd: FloatArray) -> FloatArray:
    """Attitude of an FRD body in NED -> attitude of the same body as FLU in ENU."""
    return matrix_to_quat(ENU_FROM_NED @ quat_to_matrix(q_ned_frd) @ FLU_FROM_FRD)


def quat_enu_flu_to_ned_frd(q_enu_flu: FloatArray) -> FloatArray:
    """Attitude of an FLU body in ENU -> attitude of the same body as FRD in NED."""
    return matrix_to_quat(ENU_FROM_NED @ quat_to_matrix(q_enu_flu) @ FLU_FROM_FRD)
