"""The MAVLink adapter's flight logic as a pure object: take-off, hold, velocity, land, failsafe.

`OffboardMachine.step(now, telemetry)` returns the MAVLink messages due at `now` (the
adapter's clock) given what the autopilot last reported; the requests (`takeoff`,
`command_velocity`, `hold`, `land`) change what is asked and return. No sockets, threads
or sleeping: `MavlinkVehicle` runs it from its I/O thread, and tests drive it with a
fake clock and hand-made telemetry.

Clocks
- The setpoint stream and every retry are paced by the *vehicle's* clock: the
  autopilot's time_boot_ms (simulated time under lockstep), extrapolated between
  messages with `now` for at most `extrapolate_s` (`Telemetry.vehicle_now`).
- Link loss is measured on `now` (wall clock on hardware, simulated time in lockstep).

Phases: IDLE -> takeoff() -> WAIT_READY (estimator) -> PRESTREAM (setpoints for
`prestream_s`) -> REQUEST_OFFBOARD -> ARMING -> CLIMB -> HOLD <-> VELOCITY;
land() -> LANDING -> IDLE (landed); FAILSAFE on link loss or when PX4 leaves OFFBOARD.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from fan_core.types import FlightMode, FloatArray, VelocityCommand
from fan_core.vehicle import px4
from fan_core.vehicle.base import VehicleError, check_command
from fan_core.vehicle.frames import enu_to_ned, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu
from fan_core.vehicle.mavlink_settings import MavlinkSettings
from fan_core.vehicle.setpoints import clamp_yaw_rate, climb_toward, shape_velocity, toward
from fan_core.vehicle.telemetry import Telemetry

log = logging.getLogger(__name__)

ACK_GRACE_S = 1.2  # > PX4's 1 s HEARTBEAT period
STOPPED_MPS = 0.2  # HOLD keeps the position where the vehicle slowed below this
HEARTBEAT_PERIOD_S = 1.0  # the adapter's own HEARTBEAT (MAVLink: 1 Hz)
STREAM_REQUESTS = 3  # SET_MESSAGE_INTERVAL is asked this many times, a second apart


class Phase(Enum):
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


TAKEOFF_PHASES = (Phase.WAIT_READY, Phase.PRESTREAM, Phase.REQUEST_OFFBOARD, Phase.ARMING,
                  Phase.CLIMB)
STREAMING_PHASES = (Phase.PRESTREAM, Phase.REQUEST_OFFBOARD, Phase.ARMING, Phase.CLIMB,
                    Phase.HOLD, Phase.VELOCITY)
OFFBOARD_PHASES = (Phase.CLIMB, Phase.HOLD, Phase.VELOCITY)
_MODE_OF_PHASE = {Phase.HOLD: FlightMode.HOLD, Phase.VELOCITY: FlightMode.VELOCITY,
                  Phase.LANDING: FlightMode.LANDING}
_MODE_OF_PX4_AUTO = {px4.AUTO_LOITER: FlightMode.HOLD, px4.AUTO_LAND: FlightMode.LANDING,
                     px4.AUTO_TAKEOFF: FlightMode.TAKEOFF}


@dataclass
class Flight:
    """What the adapter is doing (all ENU, vehicle time)."""

    phase: Phase = Phase.IDLE
    phase_since: float = 0.0
    last_request: float = -1e9  # vehicle time of the last mode/arm/land request
    target_altitude: float = 0.0  # above the take-off point
    home_enu: FloatArray | None = None
    hold_point: FloatArray = field(default_factory=lambda: np.zeros(3))
    braking: bool = False  # HOLD: stop first, then keep the point where the vehicle stopped
    hold_yaw: float = 0.0
    command: VelocityCommand | None = None
    command_time: float = 0.0
    next_setpoint: float = 0.0
    landed: bool = False
    link_lost: bool = False
    error: str | None = None


class OffboardMachine:
    """Flies PX4 in OFFBOARD with velocity setpoints; see the module docstring."""

    def __init__(self, settings: MavlinkSettings) -> None:
        self.settings = settings
        self.flight = Flight()
        self._last_heartbeat_sent = -1e9
        self._stream_requests_left = STREAM_REQUESTS
        self._last_stream_request = -1e9
        self._pending: dict[int, int] = {}  # command sent -> the state its ACCEPTED ack means

    # ------------------------------------------------------------------ queries

    @property
    def phase(self) -> Phase:
        return self.flight.phase

    @property
    def error(self) -> str | None:
        return self.flight.error

    @property
    def link_lost(self) -> bool:
        return self.flight.link_lost

    def mode(self, tel: Telemetry) -> FlightMode:
        flight = self.flight
        if flight.link_lost or flight.phase is Phase.FAILSAFE:
            return FlightMode.FAILSAFE
        if flight.phase in _MODE_OF_PHASE:
            return _MODE_OF_PHASE[flight.phase]
        if flight.phase in TAKEOFF_PHASES:
            return FlightMode.TAKEOFF
        if not tel.armed:
            return FlightMode.LANDED if flight.landed else FlightMode.DISARMED
        # Armed, but flown by someone else (pilot, mission, PX4 failsafe).
        auto = px4.sub_mode(tel.custom_mode) if _main(tel) == px4.MAIN_MODE_AUTO else -1
        return _MODE_OF_PX4_AUTO.get(auto, FlightMode.FAILSAFE)

    def position_enu(self, tel: Telemetry) -> FloatArray:
        return ned_to_enu(tel.position_ned) + np.asarray(self.settings.origin_enu, dtype=float)

    # ------------------------------------------------------------------ requests

    def takeoff(self, altitude_m: float, now: float, tel: Telemetry) -> None:
        ceiling = self.settings.geofence_max_altitude
        if not altitude_m > 0.0 or not np.isfinite(altitude_m):
            raise VehicleError(f"takeoff altitude {altitude_m} m: must be a finite number > 0")
        if altitude_m > ceiling:
            raise VehicleError(f"takeoff altitude {altitude_m} m is above the geofence "
                               f"ceiling {ceiling} m (raise geofence_max_altitude)")
        self.flight.target_altitude = float(altitude_m)
        self.flight.error = None
        self._set_phase(Phase.WAIT_READY, tel.vehicle_now(now))

    def command_velocity(self, command: VelocityCommand, now: float, tel: Telemetry) -> None:
        """Fly `command` from HOLD or VELOCITY. Refused with VehicleError when a field is
        not finite or the vehicle is on the ground; ignored while taking off, landing or
        in FAILSAFE (those end by themselves or by an explicit request)."""
        check_command(command)
        flight = self.flight
        if flight.phase is Phase.IDLE and not tel.armed:
            raise VehicleError("send_velocity refused: the vehicle is on the ground; call "
                               "takeoff(altitude_m) first and wait for HOLD")
        if flight.phase not in (Phase.HOLD, Phase.VELOCITY):
            return
        flight.command = command
        flight.command_time = tel.vehicle_now(now)
        if flight.phase is Phase.HOLD:
            self._set_phase(Phase.VELOCITY, flight.command_time)

    def hold(self, now: float, tel: Telemetry) -> None:
        flight = self.flight
        if flight.phase in TAKEOFF_PHASES and flight.phase is not Phase.CLIMB:
            return  # still on the ground: take-off ends in HOLD anyway
        if not tel.armed:
            raise VehicleError("hold refused: the vehicle is not armed (on the ground); call "
                               "takeoff(altitude_m) first")
        flight.error = None
        self._hold_here(tel)
        t = tel.vehicle_now(now)
        if self._offboard(tel):
            self._set_phase(Phase.HOLD, t)
        else:  # recover from FAILSAFE/another mode: stream, then ask for OFFBOARD
            self._set_phase(Phase.PRESTREAM, t)

    def land(self, now: float, tel: Telemetry) -> None:
        if self.flight.phase is Phase.LANDING:
            return
        if self.flight.phase is Phase.IDLE and not tel.armed:
            return  # on the ground: nothing to do
        self.flight.error = None
        self._set_phase(Phase.LANDING, tel.vehicle_now(now))

    def fail(self, reason: str, now: float, tel: Telemetry) -> None:
        """Stop commanding (FAILSAFE, latched) with `reason`."""
        self._fail(reason, tel.vehicle_now(now))

    def close_messages(self, now: float, tel: Telemetry) -> list[mavlink2.MAVLink_message]:
        """Best effort when the adapter closes while flying: leave the vehicle landing
        rather than waiting for the offboard-loss failsafe to pick an action."""
        if tel.armed and not self.flight.link_lost and self.flight.phase is not Phase.LANDING:
            self._set_phase(Phase.LANDING, tel.vehicle_now(now))
            self.flight.last_request = tel.vehicle_now(now)
            return [self._command(mavlink2.MAV_CMD_NAV_LAND, *([float("nan")] * 7))]
        return []

    # ------------------------------------------------------------------ events

    def receive(self, msg: mavlink2.MAVLink_message, now: float, tel: Telemetry) -> None:
        """COMMAND_ACKs from the autopilot (after `tel.update(msg, now)`)."""
        if msg.get_type() != "COMMAND_ACK":
            return
        command, result = int(msg.command), int(msg.result)
        if result == mavlink2.MAV_RESULT_ACCEPTED:
            self._on_accepted(command, now, tel)
        elif result != mavlink2.MAV_RESULT_IN_PROGRESS:
            self._on_refused(command, result, tel)

    def step(self, now: float, tel: Telemetry) -> list[mavlink2.MAVLink_message]:
        """The messages due at `now`: HEARTBEAT, stream requests, mode/arm/land requests,
        setpoints. Also advances the phases (take-off progress, stale commands, landing,
        link loss, PX4 leaving OFFBOARD)."""
        out: list[mavlink2.MAVLink_message] = []
        self._check_link(now, tel)
        if now - self._last_heartbeat_sent >= HEARTBEAT_PERIOD_S:
            self._last_heartbeat_sent = now
            out.append(mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink2.MAV_STATE_ACTIVE, 3))
        if tel.vehicle_time is None or self.flight.link_lost:
            return out
        t = tel.vehicle_now(now)
        out += self._request_streams(t)
        out += self._advance(t, now, tel)
        out += self._stream_setpoint(t, tel)
        return out

    # ------------------------------------------------------------------ link

    def _check_link(self, now: float, tel: Telemetry) -> None:
        flight, s = self.flight, self.settings
        if tel.heartbeat_clock is None:
            return
        silent = now - tel.heartbeat_clock > s.heartbeat_timeout_s
        if flight.link_lost and not silent:
            flight.link_lost = False
            log.warning("MAVLink: heartbeats are back; still FAILSAFE until hold(), "
                        "takeoff() or land()")
        elif silent and not flight.link_lost:
            flight.link_lost = True
            if flight.phase in STREAMING_PHASES or flight.phase is Phase.WAIT_READY:
                # A landing goes on in PX4 (AUTO.LAND) and resumes here when the link does.
                self._fail(f"no HEARTBEAT from system {s.target_system} for "
                           f"{s.heartbeat_timeout_s:.1f} s: link lost, stopped commanding "
                           f"(PX4 acts per COM_OBL_RC_ACT after COM_OF_LOSS_T)",
                           tel.vehicle_now(now),
                           then=Phase.FAILSAFE if tel.armed else Phase.IDLE)
            log.error("MAVLink link lost (no heartbeat for %.1f s)", s.heartbeat_timeout_s)

    def _request_streams(self, t: float) -> list[mavlink2.MAVLink_message]:
        if self._stream_requests_left <= 0 or t - self._last_stream_request < 1.0:
            return []
        self._stream_requests_left -= 1
        self._last_stream_request = t
        rate = self.settings.telemetry_rate_hz
        return [self._command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / hz)
                for msg_id, hz in ((mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, rate),
                                   (mavlink2.MAVLINK_MSG_ID_ATTITUDE, 2.0 * rate))]

    # ------------------------------------------------------------------ phases

    def _advance(self, t: float, now: float, tel: Telemetry) -> list[mavlink2.MAVLink_message]:
        flight, s = self.flight, self.settings
        phase, elapsed = flight.phase, t - flight.phase_since
        if phase in OFFBOARD_PHASES and not self._offboard(tel):
            self._fail(f"PX4 left OFFBOARD (custom_mode {tel.custom_mode}, armed={tel.armed}): "
                       f"pilot or autopilot took over; call hold() or land() to command again",
                       t)
        elif phase is Phase.WAIT_READY:
            if tel.ready(t):
                self._start_takeoff(t, tel)
            elif elapsed > s.ready_deadline_s:
                self._fail(f"take-off: no valid local position after {elapsed:.0f} s "
                           f"(estimator flags {tel.estimator_flags}); check GPS/EKF", t,
                           then=Phase.IDLE)
        elif phase is Phase.PRESTREAM and elapsed >= s.prestream_s:
            # CLIMB ends at once when the hold point is here (hold() recovering OFFBOARD).
            self._set_phase(Phase.CLIMB if self._offboard(tel) else Phase.REQUEST_OFFBOARD, t)
        elif phase is Phase.REQUEST_OFFBOARD:
            if _main(tel) == px4.MAIN_MODE_OFFBOARD:
                self._set_phase(Phase.CLIMB if tel.armed else Phase.ARMING, t)
            else:
                return self._retry(t, elapsed, "OFFBOARD mode", tel,
                                   mavlink2.MAV_CMD_DO_SET_MODE,
                                   float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                   float(px4.MAIN_MODE_OFFBOARD))
        elif phase is Phase.ARMING:
            if tel.armed:
                self._set_phase(Phase.CLIMB, t)
            else:
                return self._retry(t, elapsed, "arming", tel,
                                   mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        elif phase is Phase.CLIMB:
            if abs(self.position_enu(tel)[2] - flight.hold_point[2]) < s.altitude_tolerance:
                self._set_phase(Phase.HOLD, t)
        elif phase is Phase.HOLD and flight.braking:
            if np.linalg.norm(tel.velocity_ned) < STOPPED_MPS:
                flight.hold_point = self.position_enu(tel)
                flight.braking = False
        elif phase is Phase.VELOCITY and t - flight.command_time > s.command_timeout_s + (
                0.0 if flight.command is None else flight.command.plan_s):
            self._hold_here(tel)
            self._set_phase(Phase.HOLD, t)
        elif phase is Phase.LANDING:
            return self._advance_landing(t, tel)
        return []

    def _advance_landing(self, t: float, tel: Telemetry) -> list[mavlink2.MAVLink_message]:
        flight = self.flight
        if not tel.armed and (flight.landed or t - flight.phase_since > 0.5):
            flight.landed = True
            self._set_phase(Phase.IDLE, t)
        elif (_auto_sub_mode(tel) != px4.AUTO_LAND
              and t - flight.last_request >= self.settings.retry_s):
            # Landing is the abort path: keep asking, never give up.
            flight.last_request = t
            return [self._command(mavlink2.MAV_CMD_NAV_LAND, *([float("nan")] * 7))]
        return []

    def _retry(self, t: float, elapsed: float, what: str, tel: Telemetry, command: int,
               *params: float) -> list[mavlink2.MAVLink_message]:
        flight = self.flight
        if elapsed > self.settings.request_deadline_s:
            reason = tel.last_status_text or flight.error or "no reason given"
            self._fail(f"take-off: PX4 did not confirm {what} within "
                       f"{self.settings.request_deadline_s:.0f} s ({reason})", t,
                       then=Phase.IDLE)
        elif t - flight.last_request >= self.settings.retry_s:
            flight.last_request = t
            return [self._command(command, *params)]
        return []

    def _start_takeoff(self, t: float, tel: Telemetry) -> None:
        flight = self.flight
        here = self.position_enu(tel)
        if flight.home_enu is None or not tel.armed:
            # Airborne already (a vehicle flown here by a pilot): PX4's home, if known.
            home = tel.home_ned if tel.armed else None
            flight.home_enu = here if home is None else (
                ned_to_enu(home) + np.asarray(self.settings.origin_enu, dtype=float))
        flight.landed = False
        flight.hold_point = np.array([here[0], here[1], flight.home_enu[2]
                                      + flight.target_altitude])
        flight.braking = False
        flight.hold_yaw = yaw_ned_to_enu(tel.yaw_ned)
        self._set_phase(Phase.PRESTREAM, t)

    def _hold_here(self, tel: Telemetry) -> None:
        flight = self.flight
        flight.hold_point = self.position_enu(tel)
        flight.braking = True
        flight.hold_yaw = yaw_ned_to_enu(tel.yaw_ned)
        flight.command = None

    def _set_phase(self, phase: Phase, t: float) -> None:
        flight = self.flight
        if phase is not flight.phase:
            log.info("MAVLink vehicle: %s -> %s", flight.phase.value, phase.value)
        flight.phase = phase
        flight.phase_since = t
        flight.last_request = -1e9
        if phase in STREAMING_PHASES:
            flight.next_setpoint = min(flight.next_setpoint, t)

    def _fail(self, reason: str, t: float, then: Phase = Phase.FAILSAFE) -> None:
        log.error("MAVLink vehicle: %s", reason)
        self.flight.error = reason
        self._set_phase(then, t)

    def _on_accepted(self, command: int, now: float, tel: Telemetry) -> None:
        """PX4 acknowledges a mode change or arming only once it took effect (Commander), so
        the adapter goes on without waiting up to a second for the next HEARTBEAT."""
        if command not in self._pending:
            return
        value = self._pending.pop(command)
        if command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            tel.confirm(now, ACK_GRACE_S, armed=True)
        else:
            tel.confirm(now, ACK_GRACE_S, custom_mode=value)

    def _on_refused(self, command: int, result: int, tel: Telemetry) -> None:
        names = mavlink2.enums["MAV_CMD"], mavlink2.enums["MAV_RESULT"]
        cmd = names[0][command].name if command in names[0] else str(command)
        res = names[1][result].name if result in names[1] else str(result)
        detail = f": {tel.last_status_text}" if tel.last_status_text else ""
        self.flight.error = f"PX4 refused {cmd} ({res}){detail}"
        log.warning("MAVLink vehicle: %s", self.flight.error)

    # ------------------------------------------------------------------ setpoints

    def _stream_setpoint(self, t: float, tel: Telemetry) -> list[mavlink2.MAVLink_message]:
        flight = self.flight
        period = 1.0 / self.settings.setpoint_rate_hz
        if flight.next_setpoint > t + period:
            # The vehicle clock went back (a reboot, or a stray stamp ahead of it that the
            # next telemetry undid): a schedule left in the future would stop the stream.
            flight.next_setpoint = t
        if flight.phase not in STREAMING_PHASES or t < flight.next_setpoint:
            return []
        # Keep the schedule (exact average rate); after a gap, restart it from now.
        flight.next_setpoint = flight.next_setpoint + period
        if flight.next_setpoint <= t:
            flight.next_setpoint = t + period
        velocity, yaw, yaw_rate = self._setpoint_enu(t, tel)
        return [self._setpoint(t, velocity, yaw, yaw_rate)]

    def _setpoint_enu(self, t: float, tel: Telemetry) -> tuple[FloatArray, float | None, float]:
        flight, s = self.flight, self.settings
        here = self.position_enu(tel)
        yaw: float | None
        if flight.phase is Phase.VELOCITY and flight.command is not None:
            cmd = flight.command
            velocity = cmd.velocity_at(t - flight.command_time)  # along its plan, if any
            yaw = None if cmd.yaw is None else float(cmd.yaw)
            yaw_rate = clamp_yaw_rate(float(cmd.yaw_rate), s.speed_limits)
        elif flight.phase is Phase.HOLD and flight.braking:
            velocity, yaw, yaw_rate = np.zeros(3), flight.hold_yaw, 0.0
        elif flight.phase is Phase.CLIMB:
            velocity = climb_toward(flight.hold_point, here, s.position_gain, s.climb_speed)
            yaw, yaw_rate = flight.hold_yaw, 0.0
        elif flight.phase is Phase.HOLD:
            velocity = toward(flight.hold_point, here, s.position_gain)
            yaw, yaw_rate = flight.hold_yaw, 0.0
        else:  # on the ground before OFFBOARD: stand still, keep the heading
            velocity, yaw, yaw_rate = np.zeros(3), flight.hold_yaw, 0.0
        shaped = shape_velocity(velocity, here, flight.home_enu, s.speed_limits, s.geofence)
        return shaped, yaw, yaw_rate

    def _setpoint(self, t: float, velocity_enu: FloatArray, yaw: float | None,
                  yaw_rate: float) -> mavlink2.MAVLink_message:
        s = self.settings
        v = enu_to_ned(velocity_enu)
        if yaw is not None:
            mask, yaw_ned, rate_ned = px4.TYPE_MASK_VELOCITY_YAW, yaw_enu_to_ned(yaw), 0.0
        else:
            mask, yaw_ned, rate_ned = px4.TYPE_MASK_VELOCITY_YAW_RATE, 0.0, -yaw_rate
        return mavlink2.MAVLink_set_position_target_local_ned_message(
            int(t * 1000) & 0xFFFFFFFF, s.target_system, s.target_component,
            mavlink2.MAV_FRAME_LOCAL_NED, mask, 0.0, 0.0, 0.0,
            float(v[0]), float(v[1]), float(v[2]), 0.0, 0.0, 0.0, float(yaw_ned),
            float(rate_ned))

    def _command(self, command: int, *params: float) -> mavlink2.MAVLink_message:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if command == mavlink2.MAV_CMD_DO_SET_MODE:
            self._pending[command] = px4.custom_mode(int(p[1]), int(p[2]))
        elif command == mavlink2.MAV_CMD_NAV_LAND:
            self._pending[command] = px4.CUSTOM_MODE_AUTO_LAND
        elif command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and p[0] == 1.0:
            self._pending[command] = 1
        s = self.settings
        return mavlink2.MAVLink_command_long_message(s.target_system, s.target_component,
                                                     command, 0, *p[:7])

    def _offboard(self, tel: Telemetry) -> bool:
        return tel.armed and _main(tel) == px4.MAIN_MODE_OFFBOARD


def _main(tel: Telemetry) -> int:
    return px4.main_mode(tel.custom_mode)


def _auto_sub_mode(tel: Telemetry) -> int | None:
    return px4.sub_mode(tel.custom_mode) if _main(tel) == px4.MAIN_MODE_AUTO else None
