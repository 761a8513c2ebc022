"""PX4 through MAVLink: the same `Vehicle` for PX4 SITL (lockstep) and for real hardware.

One I/O thread owns the link. It reads telemetry, runs the take-off / hold / velocity /
land state machine and streams SET_POSITION_TARGET_LOCAL_NED setpoints. The public
methods only change what is asked and return (the `Vehicle` contract).

Clocks
- The setpoint stream and every retry are paced by the *vehicle's* clock: the
  autopilot's time_boot_ms in its telemetry (simulated time under lockstep),
  extrapolated between messages with `clock` for at most `extrapolate_s`. When PX4's
  time stands still (the simulator waits for a slow detector) no setpoints are due,
  and when it runs at 10x real time they are sent 10x as fast; either way PX4 sees
  `setpoint_rate_hz` in its own time and never its offboard-loss failsafe.
- Link loss is measured with `clock` (default: the wall clock, right for hardware;
  give the simulator's clock under lockstep, where PX4 is silent while paused).

Reactions (see docs/px4.md)
- No HEARTBEAT from the autopilot for `heartbeat_timeout_s`: the link is lost; the
  adapter reports FAILSAFE and stops commanding. PX4 sees the setpoint stream stop and,
  after COM_OF_LOSS_T, does what COM_OBL_RC_ACT says (the SITL launcher sets Hold).
- PX4 leaves OFFBOARD (pilot switch, PX4 failsafe) or disarms while the adapter flies:
  FAILSAFE, latched; the adapter never fights the pilot or the autopilot. Only an
  explicit hold(), takeoff() or land() commands the vehicle again.
- A velocity command older than `command_timeout_s` (vehicle clock) becomes a hover.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from fan_core.types import FlightMode, FloatArray, VehicleState, VelocityCommand
from fan_core.vehicle.base import Vehicle, VehicleError
from fan_core.vehicle.frames import (
    enu_to_ned,
    euler_to_quat,
    ned_to_enu,
    quat_ned_frd_to_enu_flu,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)
from fan_core.vehicle.mavlink_link import Link, UdpLink, open_link, parse_connection

log = logging.getLogger(__name__)

# SET_POSITION_TARGET_LOCAL_NED type_mask: bits set = fields ignored.
TYPE_MASK_VELOCITY_YAW = 0x09C7  # use vx, vy, vz, yaw
TYPE_MASK_VELOCITY_YAW_RATE = 0x05C7  # use vx, vy, vz, yaw_rate

# PX4 custom_mode: main mode in bits 16-23, sub mode in bits 24-31.
PX4_MAIN_MODE_POSCTL = 3
PX4_MAIN_MODE_AUTO = 4
PX4_MAIN_MODE_OFFBOARD = 6
PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_LAND = 2, 3, 6
PX4_CUSTOM_MODE_OFFBOARD = PX4_MAIN_MODE_OFFBOARD << 16  # 393216

# The estimator must report these before the adapter asks PX4 to fly.
_ESTIMATOR_READY = (mavlink2.ESTIMATOR_ATTITUDE | mavlink2.ESTIMATOR_VELOCITY_HORIZ
                    | mavlink2.ESTIMATOR_VELOCITY_VERT | mavlink2.ESTIMATOR_POS_HORIZ_REL
                    | mavlink2.ESTIMATOR_POS_VERT_ABS)
_ESTIMATOR_BAD = mavlink2.ESTIMATOR_ACCEL_ERROR | mavlink2.ESTIMATOR_GPS_GLITCH
_SIGNING_EPOCH = 1420070400  # MAVLink 2 signing timestamps count from 2015-01-01
_ACK_GRACE_S = 1.2  # > PX4's 1 s HEARTBEAT period
_STOPPED_MPS = 0.2  # HOLD keeps the position where the vehicle slowed below this


@dataclass(frozen=True)
class MavlinkSettings:
    """How to reach the vehicle and how to fly it. Distances in metres, times in seconds."""

    connection: str = "udpin:127.0.0.1:14540"
    target_system: int = 1
    target_component: int = 1
    source_system: int | None = None  # None: the vehicle's system id (a companion computer)
    source_component: int = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
    setpoint_rate_hz: float = 50.0
    telemetry_rate_hz: float = 50.0  # requested for LOCAL_POSITION_NED (ATTITUDE: twice)
    heartbeat_timeout_s: float = 3.0
    command_timeout_s: float = 0.5
    extrapolate_s: float = 0.1
    prestream_s: float = 1.2
    retry_s: float = 0.5
    request_deadline_s: float = 15.0
    ready_deadline_s: float = 120.0
    climb_speed: float = 1.0
    position_gain: float = 1.5  # 1/s: velocity per metre of error while holding/climbing
    altitude_tolerance: float = 0.2
    max_speed_xy: float = 5.0
    max_speed_up: float = 2.0
    max_speed_down: float = 1.0
    max_yaw_rate: float = 1.5
    geofence_radius: float = 100.0  # horizontal, from the take-off point
    geofence_max_altitude: float = 30.0  # above the take-off point
    origin_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)  # where PX4's local origin is
    signing_key_file: Path | None = None
    signing_key_env: str | None = None
    signing_link_id: int = 0

    def __post_init__(self) -> None:
        parse_connection(self.connection)
        if self.setpoint_rate_hz < 20.0:
            raise ValueError(f"setpoint_rate_hz={self.setpoint_rate_hz}: must be >= 20 "
                             f"(PX4 needs > 2 Hz; 20-50 Hz keeps OFFBOARD safe)")
        for name in ("telemetry_rate_hz", "heartbeat_timeout_s", "command_timeout_s",
                     "retry_s", "request_deadline_s", "ready_deadline_s", "climb_speed",
                     "position_gain", "max_speed_xy", "max_speed_up", "max_speed_down",
                     "max_yaw_rate", "geofence_radius", "geofence_max_altitude"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name}={getattr(self, name)}: must be > 0")
        if self.signing_key_file is not None and self.signing_key_env is not None:
            raise ValueError("signing: give signing_key_file or signing_key_env, not both")


def load_signing_key(settings: MavlinkSettings) -> bytes | None:
    """The 32-byte MAVLink 2 signing key, from a file or an environment variable.

    Accepted: 64 hex characters (file or variable) or a file of exactly 32 raw bytes.
    Errors never show the key.
    """
    if settings.signing_key_file is not None:
        path = Path(settings.signing_key_file)
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise ValueError(f"signing key file {path}: cannot read it ({exc.strerror})") from exc
        source = f"signing key file {path}"
    elif settings.signing_key_env is not None:
        text = os.environ.get(settings.signing_key_env)
        if not text:
            raise ValueError(f"signing key: environment variable {settings.signing_key_env} "
                             f"is not set (export 64 hex characters)")
        raw = text.encode()
        source = f"environment variable {settings.signing_key_env}"
    else:
        return None
    if len(raw) == 32:
        return raw
    text = raw.decode("ascii", errors="replace").strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    raise ValueError(f"{source}: expected 64 hex characters or 32 raw bytes "
                     f"(got {len(raw)} bytes); make one with `openssl rand -hex 32`")


class _Phase(Enum):
    IDLE = "idle"
    WAIT_READY = "wait_ready"
    PRESTREAM = "prestream"
    REQUEST_OFFBOARD = "request_offboard"
    ARMING = "arming"
    CLIMB = "climb"
    HOLD = "hold"
    VELOCITY = "velocity"
    LANDING = "landing"
    FAILSAFE = "failsafe"


_TAKEOFF_PHASES = (_Phase.WAIT_READY, _Phase.PRESTREAM, _Phase.REQUEST_OFFBOARD, _Phase.ARMING,
                   _Phase.CLIMB)
_STREAMING_PHASES = (_Phase.PRESTREAM, _Phase.REQUEST_OFFBOARD, _Phase.ARMING, _Phase.CLIMB,
                     _Phase.HOLD, _Phase.VELOCITY)
_OFFBOARD_PHASES = (_Phase.CLIMB, _Phase.HOLD, _Phase.VELOCITY)


@dataclass
class _Telemetry:
    """What the autopilot last told us, in its own frames (NED/FRD) and clock."""

    vehicle_time: float | None = None  # s, autopilot boot time (sim time in lockstep)
    clock_at_vehicle_time: float = 0.0
    position_ned: FloatArray = field(default_factory=lambda: np.zeros(3))
    velocity_ned: FloatArray = field(default_factory=lambda: np.zeros(3))
    quaternion_ned_frd: FloatArray = field(default_factory=lambda: np.array([1.0, 0, 0, 0]))
    position_time: float | None = None
    attitude_time: float | None = None
    estimator_flags: int | None = None
    prearm_ok: bool | None = None  # SYS_STATUS pre-arm check bit, None if not reported
    home_ned: FloatArray | None = None
    heartbeat_clock: float | None = None  # `clock` time of the last autopilot HEARTBEAT
    armed: bool = False
    custom_mode: int = 0
    is_px4: bool = False


@dataclass
class _Flight:
    """What the adapter is doing (all ENU)."""

    phase: _Phase = _Phase.IDLE
    phase_since: float = 0.0  # vehicle time
    last_request: float = -1e9  # vehicle time of the last mode/arm/land request
    target_altitude: float = 0.0  # above the take-off point
    home_enu: FloatArray | None = None
    hold_point: FloatArray = field(default_factory=lambda: np.zeros(3))
    braking: bool = False  # HOLD: stop first, then keep the point where the vehicle stopped
    hold_yaw: float = 0.0
    command: VelocityCommand | None = None
    command_time: float = 0.0  # vehicle time the command arrived
    next_setpoint: float = 0.0
    landed: bool = False
    link_lost: bool = False
    error: str | None = None


class MavlinkVehicle(Vehicle):
    """A PX4 vehicle over MAVLink (UDP for SITL/IP telemetry, serial for radios/USB)."""

    def __init__(self, settings: MavlinkSettings | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._settings = settings or MavlinkSettings()
        self._clock = clock
        key = load_signing_key(self._settings)
        self._link: Link = open_link(parse_connection(self._settings.connection))
        src = self._settings.source_system or self._settings.target_system
        self._mav = mavlink2.MAVLink(self._link, srcSystem=src,
                                     srcComponent=self._settings.source_component)
        self._mav.robust_parsing = True
        if key is not None:
            self._enable_signing(key)
        self._lock = threading.Lock()
        self._progress = threading.Condition(self._lock)  # notified after each I/O round
        self._telemetry = _Telemetry()
        self._flight = _Flight()
        self._last_heartbeat_sent = -1e9
        self._stream_requests_left = 3
        self._last_stream_request = -1e9
        self._last_status_text: str | None = None
        self._pending: dict[int, int] = {}  # command sent -> the state its ACCEPTED ack means
        self._acked_mode: int | None = None
        self._acked_armed = False
        self._acked_until = -1e9  # vehicle time until heartbeats may lag behind an ack
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-vehicle", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- public API

    @property
    def settings(self) -> MavlinkSettings:
        return self._settings

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound UDP address (host, port), e.g. to find an ephemeral port; None on serial."""
        return self._link.local_address if isinstance(self._link, UdpLink) else None

    @property
    def connected(self) -> bool:
        with self._lock:
            return self._telemetry.heartbeat_clock is not None and not self._flight.link_lost

    @property
    def link_lost(self) -> bool:
        with self._lock:
            return self._flight.link_lost

    @property
    def ready(self) -> bool:
        """A valid local position, and PX4's pre-arm checks pass (where it reports them)."""
        with self._lock:
            t = self._vehicle_now()
            return self._ready(t) and self._telemetry.prearm_ok is not False

    @property
    def error(self) -> str | None:
        """Why the last request failed or why the adapter is in FAILSAFE (None if all is well)."""
        with self._lock:
            return self._flight.error

    def wait_for_vehicle_time(self, t: float, timeout_s: float) -> bool:
        """Block (at most `timeout_s`, wall clock) until telemetry stamped `t` or later
        (vehicle clock) has been handled and the setpoints due by then are sent.

        For lockstep simulation, where the simulator can otherwise run ahead of this
        thread: calling it every few steps bounds how late, in simulated time, PX4 gets
        its setpoints, whatever the machine's load. False on timeout.
        """
        with self._progress:
            return self._progress.wait_for(
                lambda: (self._telemetry.vehicle_time or -1.0) >= t, timeout_s)

    def state(self) -> VehicleState:
        with self._lock:
            tel, flight = self._telemetry, self._flight
            return VehicleState(
                timestamp=tel.vehicle_time or 0.0,
                position=self._position_enu(),
                velocity=ned_to_enu(tel.velocity_ned),
                quaternion=quat_ned_frd_to_enu_flu(tel.quaternion_ned_frd),
                mode=self._mode(tel, flight),
            )

    def takeoff(self, altitude_m: float) -> None:
        if not altitude_m > 0.0:
            raise VehicleError(f"takeoff altitude {altitude_m} m: must be > 0")
        if altitude_m > self._settings.geofence_max_altitude:
            raise VehicleError(f"takeoff altitude {altitude_m} m is above the geofence "
                               f"ceiling {self._settings.geofence_max_altitude} m "
                               f"(raise geofence_max_altitude)")
        with self._lock:
            self._flight.target_altitude = float(altitude_m)
            self._flight.error = None
            self._set_phase(_Phase.WAIT_READY)

    def send_velocity(self, command: VelocityCommand) -> None:
        with self._lock:
            if self._flight.phase not in (_Phase.HOLD, _Phase.VELOCITY):
                return  # not flying under our control (taking off, landing, FAILSAFE)
            self._flight.command = command
            self._flight.command_time = self._vehicle_now()
            if self._flight.phase is _Phase.HOLD:
                self._set_phase(_Phase.VELOCITY)

    def hold(self) -> None:
        with self._lock:
            flight = self._flight
            if flight.phase in _TAKEOFF_PHASES and flight.phase is not _Phase.CLIMB:
                return  # still on the ground: take-off ends in HOLD anyway
            if not self._telemetry.armed:
                flight.error = "hold: the vehicle is not armed; call takeoff() first"
                return
            flight.error = None
            self._hold_here()
            if self._px4_offboard():
                self._set_phase(_Phase.HOLD)
            else:  # recover from FAILSAFE/another mode: stream, then ask for OFFBOARD
                self._set_phase(_Phase.PRESTREAM)

    def land(self) -> None:
        with self._lock:
            if self._flight.phase is _Phase.LANDING:
                return
            self._flight.error = None
            self._set_phase(_Phase.LANDING)
            self._flight.last_request = -1e9

    def close(self) -> None:
        if self._stop.is_set():
            return
        with self._lock:
            flying = self._telemetry.armed and not self._flight.link_lost
            if flying and self._flight.phase is not _Phase.LANDING:
                # Best effort: leave the vehicle landing rather than waiting for the
                # offboard-loss failsafe to pick an action.
                self._send_command(mavlink2.MAV_CMD_NAV_LAND, *([float("nan")] * 7))
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._link.close()

    # ---------------------------------------------------------------- I/O thread

    def _run(self) -> None:
        poll_s = 0.25 / self._settings.setpoint_rate_hz
        while not self._stop.is_set():
            try:
                data = self._link.read(poll_s)
            except OSError as exc:
                with self._lock:
                    self._flight.error = f"link read failed: {exc}"
                time.sleep(poll_s)
                continue
            messages = self._mav.parse_buffer(data) if data else None
            with self._lock:
                for msg in messages or ():
                    self._handle(msg)
                self._tick()
                self._progress.notify_all()

    def _handle(self, msg: mavlink2.MAVLink_message) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA" or msg.get_srcSystem() != self._settings.target_system:
            return
        if msg.get_srcComponent() != self._settings.target_component:
            return
        tel = self._telemetry
        if kind == "HEARTBEAT":
            if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
                return  # a GCS or companion on the vehicle's system id, not the autopilot
            tel.heartbeat_clock = self._clock()
            tel.is_px4 = msg.autopilot == mavlink2.MAV_AUTOPILOT_PX4
            armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            if not self._contradicts_ack(armed, int(msg.custom_mode)):
                tel.armed, tel.custom_mode = armed, int(msg.custom_mode)
            if self._flight.link_lost:
                self._flight.link_lost = False
                log.warning("MAVLink: heartbeats are back; still FAILSAFE until hold(), "
                            "takeoff() or land()")
        elif kind == "LOCAL_POSITION_NED":
            self._advance_vehicle_time(msg.time_boot_ms)
            tel.position_ned = np.array([msg.x, msg.y, msg.z])
            tel.velocity_ned = np.array([msg.vx, msg.vy, msg.vz])
            tel.position_time = tel.vehicle_time
        elif kind == "ATTITUDE":
            self._advance_vehicle_time(msg.time_boot_ms)
            tel.quaternion_ned_frd = euler_to_quat(msg.roll, msg.pitch, msg.yaw)
            tel.attitude_time = tel.vehicle_time
        elif kind == "ESTIMATOR_STATUS":
            tel.estimator_flags = int(msg.flags)
        elif kind == "SYS_STATUS":
            # PX4 sets the pre-arm bit in `health` only, never in `present`.
            prearm = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
            reported = tel.is_px4 or msg.onboard_control_sensors_present & prearm
            tel.prearm_ok = bool(msg.onboard_control_sensors_health & prearm) if reported else None
        elif kind == "HOME_POSITION":
            tel.home_ned = np.array([msg.x, msg.y, msg.z])
        elif kind == "STATUSTEXT" and msg.severity <= mavlink2.MAV_SEVERITY_WARNING:
            self._last_status_text = str(msg.text)
        elif kind == "COMMAND_ACK" and msg.result == mavlink2.MAV_RESULT_ACCEPTED:
            self._on_command_accepted(int(msg.command))
        elif kind == "COMMAND_ACK" and msg.result != mavlink2.MAV_RESULT_IN_PROGRESS:
            self._on_command_refused(int(msg.command), int(msg.result))

    def _advance_vehicle_time(self, time_boot_ms: int) -> None:
        tel = self._telemetry
        t = time_boot_ms / 1000.0
        # Telemetry streams are not ordered with each other: keep the clock monotonic,
        # except after an autopilot reboot (a jump back of more than a few seconds).
        if tel.vehicle_time is None or t > tel.vehicle_time or t < tel.vehicle_time - 5.0:
            tel.vehicle_time = t
            tel.clock_at_vehicle_time = self._clock()

    def _vehicle_now(self) -> float:
        """Vehicle time, extrapolated a little with `clock` between telemetry messages."""
        tel = self._telemetry
        if tel.vehicle_time is None:
            return 0.0
        ahead = min(max(self._clock() - tel.clock_at_vehicle_time, 0.0),
                    self._settings.extrapolate_s)
        return tel.vehicle_time + ahead

    def _tick(self) -> None:
        now = self._clock()
        self._check_link(now)
        if now - self._last_heartbeat_sent >= 1.0:
            self._last_heartbeat_sent = now
            self._mav.heartbeat_send(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                                     mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                                     mavlink2.MAV_STATE_ACTIVE)
        if self._telemetry.vehicle_time is None or self._flight.link_lost:
            return
        t = self._vehicle_now()
        self._request_streams(t)
        self._advance_phase(t)
        self._stream_setpoint(t)

    def _check_link(self, now: float) -> None:
        tel, flight = self._telemetry, self._flight
        if tel.heartbeat_clock is None or flight.link_lost:
            return
        if now - tel.heartbeat_clock > self._settings.heartbeat_timeout_s:
            flight.link_lost = True
            if flight.phase in _STREAMING_PHASES or flight.phase is _Phase.WAIT_READY:
                # A landing goes on in PX4 (AUTO.LAND) and resumes here when the link does.
                self._fail(f"no HEARTBEAT from system {self._settings.target_system} for "
                           f"{self._settings.heartbeat_timeout_s:.1f} s: link lost, stopped "
                           f"commanding (PX4 acts per COM_OBL_RC_ACT after COM_OF_LOSS_T)",
                           then=_Phase.FAILSAFE if tel.armed else _Phase.IDLE)
            log.error("MAVLink link lost (no heartbeat for %.1f s)",
                      self._settings.heartbeat_timeout_s)

    def _request_streams(self, t: float) -> None:
        if self._stream_requests_left <= 0 or t - self._last_stream_request < 1.0:
            return
        self._stream_requests_left -= 1
        self._last_stream_request = t
        rate = self._settings.telemetry_rate_hz
        for msg_id, hz in ((mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, rate),
                           (mavlink2.MAVLINK_MSG_ID_ATTITUDE, 2.0 * rate)):
            self._send_command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id),
                               1e6 / hz, 0, 0, 0, 0, 0)

    # ---------------------------------------------------------------- state machine

    def _advance_phase(self, t: float) -> None:
        flight, tel, s = self._flight, self._telemetry, self._settings
        phase, elapsed = flight.phase, t - flight.phase_since
        if phase in _OFFBOARD_PHASES and not self._px4_offboard():
            self._fail(f"PX4 left OFFBOARD (custom_mode {tel.custom_mode}, armed={tel.armed}): "
                       f"pilot or autopilot took over; call hold() or land() to command again")
        elif phase is _Phase.WAIT_READY:
            if self._ready(t):
                self._start_takeoff()
            elif elapsed > self._settings.ready_deadline_s:
                self._fail(f"take-off: no valid local position after {elapsed:.0f} s "
                           f"(estimator flags {tel.estimator_flags}); check GPS/EKF",
                           then=_Phase.IDLE)
        elif phase is _Phase.PRESTREAM and elapsed >= self._settings.prestream_s:
            # CLIMB ends at once when the hold point is here (hold() recovering OFFBOARD).
            self._set_phase(_Phase.CLIMB if self._px4_offboard() else _Phase.REQUEST_OFFBOARD)
        elif phase is _Phase.REQUEST_OFFBOARD:
            if self._px4_main_mode() == PX4_MAIN_MODE_OFFBOARD:
                self._set_phase(_Phase.CLIMB if tel.armed else _Phase.ARMING)
            else:
                self._retry(t, elapsed, "OFFBOARD mode", mavlink2.MAV_CMD_DO_SET_MODE,
                            float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                            float(PX4_MAIN_MODE_OFFBOARD), 0, 0, 0, 0, 0)
        elif phase is _Phase.ARMING:
            if tel.armed:
                self._set_phase(_Phase.CLIMB)
            else:
                self._retry(t, elapsed, "arming", mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
                            1, 0, 0, 0, 0, 0, 0)
        elif phase is _Phase.CLIMB:
            if abs(self._position_enu()[2] - flight.hold_point[2]) < s.altitude_tolerance:
                self._set_phase(_Phase.HOLD)
        elif phase is _Phase.HOLD and flight.braking:
            if np.linalg.norm(ned_to_enu(tel.velocity_ned)) < _STOPPED_MPS:
                flight.hold_point = self._position_enu()
                flight.braking = False
        elif phase is _Phase.VELOCITY and t - flight.command_time > s.command_timeout_s:
            self._hold_here()
            self._set_phase(_Phase.HOLD)
        elif phase is _Phase.LANDING:
            self._advance_landing(t)

    def _advance_landing(self, t: float) -> None:
        flight, tel = self._flight, self._telemetry
        if not tel.armed and (flight.landed or t - flight.phase_since > 0.5):
            flight.landed = True
            self._set_phase(_Phase.IDLE)
        elif (self._px4_auto_sub_mode() != PX4_AUTO_LAND
              and t - flight.last_request >= self._settings.retry_s):
            # Landing is the abort path: keep asking, never give up.
            flight.last_request = t
            self._send_command(mavlink2.MAV_CMD_NAV_LAND, *([float("nan")] * 7))

    def _retry(self, t: float, elapsed: float, what: str, command: int, *params: float) -> None:
        flight = self._flight
        if elapsed > self._settings.request_deadline_s:
            reason = self._last_status_text or flight.error or "no reason given"
            self._fail(f"take-off: PX4 did not confirm {what} within "
                       f"{self._settings.request_deadline_s:.0f} s ({reason})", then=_Phase.IDLE)
        elif t - flight.last_request >= self._settings.retry_s:
            flight.last_request = t
            self._send_command(command, *params)

    def _ready(self, t: float) -> bool:
        tel = self._telemetry
        fresh = (tel.position_time is not None and tel.attitude_time is not None
                 and t - tel.position_time < 0.5 and t - tel.attitude_time < 0.5)
        flags = tel.estimator_flags
        return fresh and flags is not None and (flags & _ESTIMATOR_READY) == _ESTIMATOR_READY \
            and not flags & _ESTIMATOR_BAD

    def _start_takeoff(self) -> None:
        flight, tel = self._flight, self._telemetry
        here = self._position_enu()
        if flight.home_enu is None or not tel.armed:
            # Airborne already (a vehicle flown here by a pilot): PX4's home, if known.
            airborne_home = tel.home_ned if tel.armed else None
            flight.home_enu = here if airborne_home is None else self._to_world(airborne_home)
        flight.landed = False
        altitude = flight.home_enu[2] + flight.target_altitude
        flight.hold_point = np.array([here[0], here[1], altitude])
        flight.braking = False
        flight.hold_yaw = self._yaw_enu()
        self._set_phase(_Phase.PRESTREAM)

    def _hold_here(self) -> None:
        self._flight.hold_point = self._position_enu()
        self._flight.braking = True
        self._flight.hold_yaw = self._yaw_enu()
        self._flight.command = None

    def _set_phase(self, phase: _Phase) -> None:
        if phase is not self._flight.phase:
            log.info("MAVLink vehicle: %s -> %s", self._flight.phase.value, phase.value)
        self._flight.phase = phase
        self._flight.phase_since = self._vehicle_now()
        self._flight.last_request = -1e9
        if phase in _STREAMING_PHASES:
            self._flight.next_setpoint = min(self._flight.next_setpoint, self._flight.phase_since)

    def _fail(self, reason: str, then: _Phase = _Phase.FAILSAFE) -> None:
        log.error("MAVLink vehicle: %s", reason)
        self._flight.error = reason
        self._set_phase(then)

    def _on_command_accepted(self, command: int) -> None:
        """PX4 acknowledges a mode change or arming only once it took effect (Commander), so
        the adapter goes on without waiting up to a second for the next HEARTBEAT."""
        if command not in self._pending:
            return
        value = self._pending.pop(command)
        if command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            self._telemetry.armed = self._acked_armed = True
        else:
            self._telemetry.custom_mode = self._acked_mode = value
        self._acked_until = self._vehicle_now() + _ACK_GRACE_S

    def _contradicts_ack(self, armed: bool, custom_mode: int) -> bool:
        """A HEARTBEAT built just before an acknowledged change may still show the old state."""
        if self._vehicle_now() > self._acked_until:
            self._acked_mode, self._acked_armed = None, False
            return False
        stale_mode = self._acked_mode is not None and custom_mode != self._acked_mode
        return stale_mode or (self._acked_armed and not armed)

    def _on_command_refused(self, command: int, result: int) -> None:
        names = mavlink2.enums["MAV_CMD"], mavlink2.enums["MAV_RESULT"]
        cmd = names[0][command].name if command in names[0] else str(command)
        res = names[1][result].name if result in names[1] else str(result)
        detail = f": {self._last_status_text}" if self._last_status_text else ""
        self._flight.error = f"PX4 refused {cmd} ({res}){detail}"
        log.warning("MAVLink vehicle: %s", self._flight.error)

    # ---------------------------------------------------------------- setpoints

    def _stream_setpoint(self, t: float) -> None:
        flight = self._flight
        if flight.phase not in _STREAMING_PHASES or t < flight.next_setpoint:
            return
        period = 1.0 / self._settings.setpoint_rate_hz
        # Keep the schedule (exact average rate); after a gap, restart it from now.
        flight.next_setpoint = flight.next_setpoint + period
        if flight.next_setpoint <= t:
            flight.next_setpoint = t + period
        velocity, yaw, yaw_rate = self._setpoint_enu()
        self._send_setpoint(t, velocity, yaw, yaw_rate)

    def _setpoint_enu(self) -> tuple[FloatArray, float | None, float]:
        flight, s = self._flight, self._settings
        if flight.phase is _Phase.VELOCITY and flight.command is not None:
            cmd = flight.command
            velocity = np.asarray(cmd.velocity, dtype=float)
            yaw = cmd.yaw
            yaw_rate = float(np.clip(cmd.yaw_rate, -s.max_yaw_rate, s.max_yaw_rate))
        elif flight.phase is _Phase.HOLD and flight.braking:
            velocity, yaw, yaw_rate = np.zeros(3), flight.hold_yaw, 0.0
        elif flight.phase in (_Phase.CLIMB, _Phase.HOLD):
            error = flight.hold_point - self._position_enu()
            velocity = s.position_gain * error
            if flight.phase is _Phase.CLIMB:
                velocity[2] = np.clip(velocity[2], -s.climb_speed, s.climb_speed)
            yaw, yaw_rate = flight.hold_yaw, 0.0
        else:  # on the ground before OFFBOARD: stand still, keep the heading
            velocity, yaw, yaw_rate = np.zeros(3), flight.hold_yaw, 0.0
        return self._limit(velocity), yaw, yaw_rate

    def _limit(self, velocity: FloatArray) -> FloatArray:
        """Speed limits, then a soft geofence: no velocity leaving the fence, a push back in."""
        s, v = self._settings, np.array(velocity, dtype=float)
        horizontal = np.linalg.norm(v[:2])
        if horizontal > s.max_speed_xy:
            v[:2] *= s.max_speed_xy / horizontal
        home = self._flight.home_enu
        if home is not None:
            offset = self._position_enu() - home
            radius = np.linalg.norm(offset[:2])
            if radius > s.geofence_radius:
                out = offset[:2] / radius
                v[:2] -= max(float(v[:2] @ out), 0.0) * out + (radius - s.geofence_radius) * out
            if offset[2] > s.geofence_max_altitude:
                v[2] = min(v[2], -(offset[2] - s.geofence_max_altitude))
        v[2] = np.clip(v[2], -s.max_speed_down, s.max_speed_up)
        return v

    def _send_setpoint(self, t: float, velocity_enu: FloatArray, yaw: float | None,
                       yaw_rate: float) -> None:
        v = enu_to_ned(velocity_enu)
        if yaw is not None:
            mask, yaw_ned, rate_ned = TYPE_MASK_VELOCITY_YAW, yaw_enu_to_ned(yaw), 0.0
        else:
            mask, yaw_ned, rate_ned = TYPE_MASK_VELOCITY_YAW_RATE, 0.0, -yaw_rate
        self._mav.set_position_target_local_ned_send(
            int(t * 1000) & 0xFFFFFFFF, self._settings.target_system,
            self._settings.target_component, mavlink2.MAV_FRAME_LOCAL_NED, mask,
            0.0, 0.0, 0.0, float(v[0]), float(v[1]), float(v[2]), 0.0, 0.0, 0.0,
            float(yaw_ned), float(rate_ned))

    def _send_command(self, command: int, *params: float) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if command == mavlink2.MAV_CMD_DO_SET_MODE:
            self._pending[command] = (int(p[1]) << 16) | (int(p[2]) << 24)
        elif command == mavlink2.MAV_CMD_NAV_LAND:
            self._pending[command] = (PX4_MAIN_MODE_AUTO << 16) | (PX4_AUTO_LAND << 24)
        elif command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and p[0] == 1.0:
            self._pending[command] = 1
        self._mav.command_long_send(self._settings.target_system,
                                    self._settings.target_component, command, 0, *p[:7])

    # ---------------------------------------------------------------- helpers

    def _enable_signing(self, key: bytes) -> None:
        signing = self._mav.signing
        signing.secret_key = key
        signing.sign_outgoing = True
        signing.link_id = self._settings.signing_link_id
        signing.allow_unsigned_callback = None  # unsigned messages from the vehicle are dropped
        signing.timestamp = int((max(time.time(), _SIGNING_EPOCH) - _SIGNING_EPOCH) * 1e5)

    def _to_world(self, ned: FloatArray) -> FloatArray:
        return ned_to_enu(ned) + np.asarray(self._settings.origin_enu, dtype=float)

    def _position_enu(self) -> FloatArray:
        return self._to_world(self._telemetry.position_ned)

    def _yaw_enu(self) -> float:
        w, x, y, z = self._telemetry.quaternion_ned_frd
        yaw_ned = float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
        return yaw_ned_to_enu(yaw_ned)

    def _px4_main_mode(self) -> int:
        return (self._telemetry.custom_mode >> 16) & 0xFF

    def _px4_auto_sub_mode(self) -> int | None:
        if self._px4_main_mode() != PX4_MAIN_MODE_AUTO:
            return None
        return (self._telemetry.custom_mode >> 24) & 0xFF

    def _px4_offboard(self) -> bool:
        return self._telemetry.armed and self._px4_main_mode() == PX4_MAIN_MODE_OFFBOARD

    def _mode(self, tel: _Telemetry, flight: _Flight) -> FlightMode:
        if flight.link_lost or flight.phase is _Phase.FAILSAFE:
            return FlightMode.FAILSAFE
        by_phase = {_Phase.HOLD: FlightMode.HOLD, _Phase.VELOCITY: FlightMode.VELOCITY,
                    _Phase.LANDING: FlightMode.LANDING}
        if flight.phase in by_phase:
            return by_phase[flight.phase]
        if flight.phase in _TAKEOFF_PHASES:
            return FlightMode.TAKEOFF
        if not tel.armed:
            return FlightMode.LANDED if flight.landed else FlightMode.DISARMED
        # Armed, but flown by someone else (pilot, mission, PX4 failsafe).
        px4_auto = {PX4_AUTO_LOITER: FlightMode.HOLD, PX4_AUTO_LAND: FlightMode.LANDING,
                    PX4_AUTO_TAKEOFF: FlightMode.TAKEOFF}
        return px4_auto.get(self._px4_auto_sub_mode() or -1, FlightMode.FAILSAFE)

