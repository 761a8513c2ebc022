"""ENU/FLU (fan) <-> NED/FRD (PX4, MAVLink) conversions, used only at the MAVLink boundary.

The maths lives in `fan_core.geometry` (conventions there); this module keeps the names
that the MAVLink adapter and the sitl bridge import.
"""

from __future__ import annotations

from fan_core.geometry import (
    ENU_FROM_NED,
    FLU_FROM_FRD,
    enu_to_ned,
    euler_to_quat,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
    quat_enu_flu_to_ned_frd,
    quat_ned_frd_to_enu_flu,
    wrap_pi,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)

__all__ = [
    "ENU_FROM_NED",
    "FLU_FROM_FRD",
    "enu_to_ned",
    "euler_to_quat",
    "flu_to_frd",
    "frd_to_flu",
    "ned_to_enu",
    "quat_enu_flu_to_ned_frd",
    "quat_ned_frd_to_enu_flu",
    "wrap_pi",
    "yaw_enu_to_ned",
    "yaw_ned_to_enu",
]
