"""PX4's side of MAVLink: flight modes, custom_mode numbers, setpoint type masks.

The numbers are PX4's (checked in PX4 source: src/modules/commander/px4_custom_mode.h,
mavlink_receiver.cpp). One copy for the adapter, the sitl session and the tests' scripted
PX4, so that none of them can drift from the others.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

# SET_POSITION_TARGET_LOCAL_NED type_mask: bits set = fields ignored.
TYPE_MASK_VELOCITY_YAW = 0x09C7  # use vx, vy, vz, yaw
TYPE_MASK_VELOCITY_YAW_RATE = 0x05C7  # use vx, vy, vz, yaw_rate

# custom_mode: main mode in bits 16-23, sub mode (of AUTO) in bits 24-31.
MAIN_MODE_MANUAL = 1
MAIN_MODE_ALTCTL = 2
MAIN_MODE_POSCTL = 3
MAIN_MODE_AUTO = 4
MAIN_MODE_ACRO = 5
MAIN_MODE_OFFBOARD = 6
MAIN_MODE_STABILIZED = 7

AUTO_READY = 1
AUTO_TAKEOFF = 2
AUTO_LOITER = 3  # "Hold"
AUTO_MISSION = 4
AUTO_RTL = 5
AUTO_LAND = 6


def custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 main mode (and AUTO sub mode)."""
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


def main_mode(mode: int) -> int:
    return (mode >> 16) & 0xFF


def sub_mode(mode: int) -> int:
    return (mode >> 24) & 0xFF


CUSTOM_MODE_POSCTL = custom_mode(MAIN_MODE_POSCTL)
CUSTOM_MODE_OFFBOARD = custom_mode(MAIN_MODE_OFFBOARD)  # 393216
CUSTOM_MODE_AUTO_LOITER = custom_mode(MAIN_MODE_AUTO, AUTO_LOITER)
CUSTOM_MODE_AUTO_LAND = custom_mode(MAIN_MODE_AUTO, AUTO_LAND)

# ESTIMATOR_STATUS.flags: the estimator must report all of READY (and none of BAD)
# before the adapter asks PX4 to fly.
ESTIMATOR_READY = (mavlink2.ESTIMATOR_ATTITUDE | mavlink2.ESTIMATOR_VELOCITY_HORIZ
                   | mavlink2.ESTIMATOR_VELOCITY_VERT | mavlink2.ESTIMATOR_POS_HORIZ_REL
                   | mavlink2.ESTIMATOR_POS_VERT_ABS)
ESTIMATOR_BAD = mavlink2.ESTIMATOR_ACCEL_ERROR | mavlink2.ESTIMATOR_GPS_GLITCH

# Offboard: PX4 leaves OFFBOARD when setpoints stop for COM_OF_LOSS_T (default 1 s).
OFFBOARD_LOSS_TIMEOUT_S = 1.0
