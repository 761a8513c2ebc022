"""Rotations and frame conventions: the one home of quaternion, yaw and ENU/NED maths.

Conventions (README "Frames and units"):
- quaternions are (w, x, y, z), unit, rotating body vectors into the world frame; the
  functions that produce one return the canonical form with w >= 0 (q and -q are the
  same rotation, and a canonical sign makes results comparable);
- the world frame is ENU (x east, y north, z up), the body frame FLU (x forward, y left,
  z up); NED (x north, y east, z down) and FRD (x forward, y right, z down) appear only
  at the MAVLink boundary;
- yaw: ENU 0 = east, counter-clockwise positive; NED 0 = north, clockwise positive;
- Euler angles are Z-Y-X (yaw, then pitch, then roll), as MAVLink's ATTITUDE.

Scalar functions use `math` on Python floats: the in-process vehicle calls them at its
control rate, where numpy's per-call overhead would show.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
QuatLike = Sequence[float] | FloatArray

# Both are symmetric permutations/reflections, so each is its own inverse.
ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_FROM_FRD = np.diag([1.0, -1.0, -1.0])
# Vectors are converted by swapping and negating components, never by a matrix product:
# 0 * nan is nan, so a product would spread one non-finite component to every axis.
_SWAP_XY = [1, 0, 2]
_FLIP_Z = np.array([1.0, 1.0, -1.0])
_FLIP_YZ = np.array([1.0, -1.0, -1.0])


# --------------------------------------------------------------------------- angles
def wrap_pi(angle: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return float((angle + np.pi) % (2.0 * np.pi) - np.pi)


# --------------------------------------------------------------------------- quaternions
def quat_canonical(q: QuatLike) -> FloatArray:
    """The unit quaternion of `q`'s rotation with w >= 0."""
    quat = np.asarray(q, dtype=float)
    quat = quat / np.linalg.norm(quat)
    return quat if quat[0] >= 0.0 else -quat


def quat_multiply(a: QuatLike, b: QuatLike) -> FloatArray:
    """Hamilton product a * b: the rotation b, then a (matrix(a) @ matrix(b))."""
    aw, ax, ay, az = (float(v) for v in a)
    bw, bx, by, bz = (float(v) for v in b)
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_conjugate(q: QuatLike) -> FloatArray:
    """The inverse rotation of a unit quaternion."""
    w, x, y, z = (float(v) for v in q)
    return np.array([w, -x, -y, -z])


def quat_to_matrix(q: QuatLike) -> FloatArray:
    """Unit quaternion (w, x, y, z) -> 3x3 rotation matrix (body -> world)."""
    w, x, y, z = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(r: FloatArray) -> FloatArray:
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method:
    the branch on the largest diagonal term keeps the division well conditioned)."""
    m = np.asarray(r, dtype=float)
    trace = np.trace(m)
    if trace > 0.0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    quat = np.array(q)
    quat /= np.linalg.norm(quat)
    return quat if quat[0] >= 0.0 else -quat


def rotate(q: QuatLike, v: FloatArray) -> FloatArray:
    """Vector(s) `v` (3,) or (N, 3) in the body frame -> the world frame."""
    return np.asarray(v, dtype=float) @ quat_to_matrix(q).T


# --------------------------------------------------------------------------- yaw, Euler
def quat_to_yaw(q: QuatLike) -> float:
    """Heading of the body's x axis about the world z axis (rad, in [-pi, pi])."""
    w, x, y, z = (float(v) for v in q)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def yaw_to_quat(yaw: float) -> FloatArray:
    """Level attitude with heading `yaw` (rad): a rotation about the world z axis."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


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


def quat_to_euler(q: QuatLike) -> tuple[float, float, float]:
    """Quaternion -> Z-Y-X Euler angles (roll, pitch, yaw), pitch in [-pi/2, pi/2]."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    # Clamped: rounding can push |sin(pitch)| just past 1 at gimbal lock.
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - x * z))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


# --------------------------------------------------------------------------- ENU/FLU <-> NED/FRD
def enu_to_ned(v: FloatArray) -> FloatArray:
    """World vector(s) (..., 3), ENU -> NED; a NaN stays in its own axis."""
    return np.asarray(v, dtype=float)[..., _SWAP_XY] * _FLIP_Z


def ned_to_enu(v: FloatArray) -> FloatArray:
    return np.asarray(v, dtype=float)[..., _SWAP_XY] * _FLIP_Z


def flu_to_frd(v: FloatArray) -> FloatArray:
    """Body vector(s) (..., 3), FLU -> FRD; a NaN stays in its own axis."""
    return np.asarray(v, dtype=float) * _FLIP_YZ


def frd_to_flu(v: FloatArray) -> FloatArray:
    return np.asarray(v, dtype=float) * _FLIP_YZ


def yaw_enu_to_ned(yaw: float) -> float:
    return wrap_pi(np.pi / 2.0 - yaw)


def yaw_ned_to_enu(yaw: float) -> float:
    return wrap_pi(np.pi / 2.0 - yaw)


def quat_ned_frd_to_enu_flu(q_ned_frd: QuatLike) -> FloatArray:
    """Attitude of an FRD body in NED -> attitude of the same body as FLU in ENU."""
    return matrix_to_quat(ENU_FROM_NED @ quat_to_matrix(q_ned_frd) @ FLU_FROM_FRD)


def quat_enu_flu_to_ned_frd(q_enu_flu: QuatLike) -> FloatArray:
    """Attitude of an FLU body in ENU -> attitude of the same body as FRD in NED."""
    return matrix_to_quat(ENU_FROM_NED @ quat_to_matrix(q_enu_flu) @ FLU_FROM_FRD)
