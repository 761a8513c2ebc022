"""What the autopilot last told the MAVLink adapter, in its own frames (NED/FRD) and clock.

`Telemetry.update` folds one message in; it never raises on what a message holds and
drops a message whole when a number it reads is not finite, so that nothing downstream (setpoints,
the state the follower sees) can become NaN. Pure: no I/O, the caller passes `now`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from fan_core.types import FloatArray
from fan_core.vehicle.frames import euler_to_quat
from fan_core.vehicle.px4 import ESTIMATOR_BAD, ESTIMATOR_READY

_REBOOT_JUMP_S = 5.0  # vehicle time going back more than this: the autopilot rebooted
# Streams are not ordered with each other, but not by this much: telemetry this far behind
# the clock, _RESYNC_AFTER messages in a row, means the clock was pushed ahead by a stray
# stamp (garbled, or a spoofer on the peer's address) and the streams are right.
_DISORDER_S = 0.25
_RESYNC_AFTER = 5
_FRESH_S = 0.5  # position and attitude older than this (vehicle time) are not "ready"


def is_autopilot_heartbeat(msg: mavlink2.MAVLink_message, system: int, component: int) -> bool:
    """A HEARTBEAT of the autopilot the adapter flies (not a GCS on the same system id)."""
    return (msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == system
            and msg.get_srcComponent() == component
            and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID)


# The float fields the adapter reads, per message type. Only these must be finite: PX4
# sends NaN on purpose in fields it does not compute (ESTIMATOR_STATUS's tas_ratio and
# hagl_ratio without an airspeed sensor or range finder, for example).
USED_FLOATS: dict[str, tuple[str, ...]] = {
    "LOCAL_POSITION_NED": ("x", "y", "z", "vx", "vy", "vz"),
    "ATTITUDE": ("roll", "pitch", "yaw"),
    "HOME_POSITION": ("x", "y", "z"),
}


def all_finite(msg: mavlink2.MAVLink_message, fields: tuple[str, ...] | None = None) -> bool:
    """Every float of `fields` of `msg` (default: all of them, arrays included) is finite."""
    for name in msg.get_fieldnames() if fields is None else fields:
        value = getattr(msg, name)
        values = value if isinstance(value, (list, tuple)) else (value,)
        if any(isinstance(v, float) and not math.isfinite(v) for v in values):
            return False
    return True


@dataclass
class Telemetry:
    """Autopilot state as last reported. `now` is the adapter's clock (`clock()`)."""

    extrapolate_s: float = 0.1
    vehicle_time: float | None = None  # s, autopilot boot time (sim time in lockstep)
    clock_at_vehicle_time: float = 0.0
    position_ned: FloatArray = field(default_factory=lambda: np.zeros(3))
    velocity_ned: FloatArray = field(default_factory=lambda: np.zeros(3))
    quaternion_ned_frd: FloatArray = field(default_factory=lambda: np.array([1.0, 0, 0, 0]))
    yaw_ned: float = 0.0
    position_time: float | None = None
    attitude_time: float | None = None
    estimator_flags: int | None = None
    prearm_ok: bool | None = None  # SYS_STATUS pre-arm check bit, None if not reported
    home_ned: FloatArray | None = None
    heartbeat_clock: float | None = None  # `now` of the last autopilot HEARTBEAT
    armed: bool = False
    custom_mode: int = 0
    is_px4: bool = False
    last_status_text: str | None = None
    # A mode change or arming PX4 acknowledged: HEARTBEATs built before it may still
    # show the old state for a while (until `acked_until`, vehicle time).
    acked_mode: int | None = None
    acked_armed: bool = False
    acked_until: float = -1e9
    dropped: int = 0  # messages refused for a non-finite value
    resyncs: int = 0  # times the clock went back to the streams after a stray stamp
    _behind: int = 0  # messages in a row stamped over _DISORDER_S behind the clock
    _behind_latest: float = 0.0  # the newest of their stamps

    def vehicle_now(self, now: float) -> float:
        """Vehicle time, extrapolated a little with the adapter's clock between messages."""
        if self.vehicle_time is None:
            return 0.0
        ahead = min(max(now - self.clock_at_vehicle_time, 0.0), self.extrapolate_s)
        return self.vehicle_time + ahead

    def ready(self, t: float) -> bool:
        """Fresh position and attitude, and the estimator reports a valid local position."""
        fresh = (self.position_time is not None and self.attitude_time is not None
                 and t - self.position_time < _FRESH_S and t - self.attitude_time < _FRESH_S)
        flags = self.estimator_flags
        return (fresh and flags is not None and (flags & ESTIMATOR_READY) == ESTIMATOR_READY
                and not flags & ESTIMATOR_BAD)

    def confirm(self, now: float, grace_s: float, armed: bool | None = None,
                custom_mode: int | None = None) -> None:
        """Apply an acknowledged change at once, and keep it against older HEARTBEATs."""
        if armed is not None:
            self.armed = self.acked_armed = armed
        if custom_mode is not None:
            self.custom_mode = self.acked_mode = custom_mode
        self.acked_until = self.vehicle_now(now) + grace_s

    def update(self, msg: mavlink2.MAVLink_message, now: float) -> None:
        """Fold in one message from the autopilot (the caller checked who sent it)."""
        kind = msg.get_type()
        if not all_finite(msg, USED_FLOATS.get(kind, ())):
            self.dropped += 1  # a NaN or inf in what we read: the whole message is suspect
            return
        if kind == "HEARTBEAT":
            self._heartbeat(msg, now)
        elif kind == "LOCAL_POSITION_NED":
            self._advance_vehicle_time(msg.time_boot_ms, now)
            self.position_ned = np.array([msg.x, msg.y, msg.z], dtype=float)
            self.velocity_ned = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
            self.position_time = self.vehicle_time
        elif kind == "ATTITUDE":
            self._advance_vehicle_time(msg.time_boot_ms, now)
            self.quaternion_ned_frd = euler_to_quat(msg.roll, msg.pitch, msg.yaw)
            self.yaw_ned = float(msg.yaw)
            self.attitude_time = self.vehicle_time
        elif kind == "ESTIMATOR_STATUS":
            self.estimator_flags = int(msg.flags)
        elif kind == "SYS_STATUS":
            # PX4 sets the pre-arm bit in `health` only, never in `present`.
            prearm = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
            reported = self.is_px4 or msg.onboard_control_sensors_present & prearm
            self.prearm_ok = (bool(msg.onboard_control_sensors_health & prearm)
                              if reported else None)
        elif kind == "HOME_POSITION":
            self.home_ned = np.array([msg.x, msg.y, msg.z], dtype=float)
        elif kind == "STATUSTEXT" and msg.severity <= mavlink2.MAV_SEVERITY_WARNING:
            text = msg.text
            self.last_status_text = (text.decode("utf-8", errors="replace")
                                     if isinstance(text, bytes) else str(text))

    def _heartbeat(self, msg: mavlink2.MAVLink_message, now: float) -> None:
        if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
            return  # a GCS or companion on the vehicle's system id, not the autopilot
        self.heartbeat_clock = now
        self.is_px4 = msg.autopilot == mavlink2.MAV_AUTOPILOT_PX4
        armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        if not self._contradicts_ack(armed, int(msg.custom_mode), now):
            self.armed, self.custom_mode = armed, int(msg.custom_mode)

    def _contradicts_ack(self, armed: bool, custom_mode: int, now: float) -> bool:
        """A HEARTBEAT built just before an acknowledged change may still show the old state."""
        if self.vehicle_now(now) > self.acked_until:
            self.acked_mode, self.acked_armed = None, False
            return False
        stale_mode = self.acked_mode is not None and custom_mode != self.acked_mode
        return stale_mode or (self.acked_armed and not armed)

    def _advance_vehicle_time(self, time_boot_ms: int, now: float) -> None:
        t = time_boot_ms / 1000.0
        # Telemetry streams are not ordered with each other: keep the clock monotonic,
        # except after an autopilot reboot (a jump back of more than a few seconds) or
        # when the streams agree that one stamp ahead of them was wrong.
        if self.vehicle_time is None or t >= self.vehicle_time - _DISORDER_S:
            self._behind = 0
            if self.vehicle_time is None or t > self.vehicle_time:
                self._set_vehicle_time(t, now)
            return
        if t < self.vehicle_time - _REBOOT_JUMP_S:
            self._set_vehicle_time(t, now)
            return
        self._behind_latest = max(t, self._behind_latest) if self._behind else t
        self._behind += 1
        if self._behind >= _RESYNC_AFTER:
            self.resyncs += 1
            self._set_vehicle_time(self._behind_latest, now)

    def _set_vehicle_time(self, t: float, now: float) -> None:
        self.vehicle_time = t
        self.clock_at_vehicle_time = now
        self._behind = 0
