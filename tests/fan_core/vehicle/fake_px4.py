"""A scripted PX4 over loopback UDP: its own simulated clock, modes, arming, a point-mass.

It behaves like PX4's onboard MAVLink link as far as the adapter can tell: HEARTBEAT at
1 Hz (mode changes show on the next one), ATTITUDE at 100 Hz and LOCAL_POSITION_NED at
50 Hz stamped with its own time, ESTIMATOR_STATUS, COMMAND_ACK, OFFBOARD that needs a
setpoint stream, and Hold after 1 s without setpoints (COM_OBL_RC_ACT = 5). The mode
numbers come from fan_core.vehicle.px4, the adapter's own table.

A module, not a conftest, so that tests outside this folder (the vehicle contract) can
import it: `from tests.fan_core.vehicle.fake_px4 import FakePx4`.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from fan_core.types import FlightMode
from fan_core.vehicle import px4
from fan_core.vehicle.base import Vehicle

OFFBOARD = px4.CUSTOM_MODE_OFFBOARD
POSCTL = px4.CUSTOM_MODE_POSCTL
AUTO_LOITER = px4.CUSTOM_MODE_AUTO_LOITER
AUTO_LAND = px4.CUSTOM_MODE_AUTO_LAND
READY_FLAGS = px4.ESTIMATOR_READY


@dataclass
class Received:
    t: float  # the fake autopilot's time when the message arrived
    msg: mavlink2.MAVLink_message


@dataclass
class FakePx4State:
    armed: bool = False
    custom_mode: int = POSCTL
    position_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_ned: float = 0.0
    last_setpoint_t: float = -1e9


class FakePx4:
    def __init__(self, adapter_port: int | None, speed: float = 4.0, dt: float = 0.01,
                 key: bytes | None = None, port: int = 0) -> None:
        """`adapter_port` None: answer whoever sends first (an adapter on `udpout:`)."""
        self.speed, self.dt = speed, dt
        self.t = 0.0
        self.state = FakePx4State()
        self.received: list[Received] = []
        self.heartbeats = True
        self.paused = False
        self.estimator_flags = READY_FLAGS
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", port))
        self._sock.setblocking(False)
        self._dest = None if adapter_port is None else ("127.0.0.1", adapter_port)
        self.mav = mavlink2.MAVLink(self, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._step_count = 0
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def address(self) -> tuple[str, int]:
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    # pymavlink calls write() to send
    def write(self, data: bytes) -> None:
        if self._dest is not None:
            self._sock.sendto(data, self._dest)

    def inject(self, data: bytes) -> None:
        """Raw bytes to the adapter from this PX4's own address (its peer address)."""
        self.write(data)

    def sim_time(self) -> float:
        return self.t

    def setpoints(self, since: float = -1.0) -> list[Received]:
        with self._lock:
            return [r for r in self.received
                    if r.msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and r.t > since]

    def commands(self, command: int) -> list[Received]:
        with self._lock:
            return [r for r in self.received
                    if r.msg.get_type() == "COMMAND_LONG" and r.msg.command == command]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._receive()
            if not self.paused:
                with self._lock:
                    self._step()
            time.sleep(self.dt / self.speed)

    def _receive(self) -> None:
        while True:
            try:
                data, sender = self._sock.recvfrom(65535)
            except (BlockingIOError, ConnectionRefusedError):
                return
            if self._dest is None:
                self._dest = sender
            for msg in self.mav.parse_buffer(data) or ():
                if msg.get_type() != "BAD_DATA":
                    with self._lock:
                        self.received.append(Received(self.t, msg))
                        self._handle(msg)

    def _handle(self, msg: mavlink2.MAVLink_message) -> None:
        s = self.state
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            s.last_setpoint_t = self.t
            if s.armed and s.custom_mode == OFFBOARD:
                s.velocity_ned = np.array([msg.vx, msg.vy, msg.vz])
                if msg.type_mask == px4.TYPE_MASK_VELOCITY_YAW:
                    s.yaw_ned = msg.yaw
        elif kind == "COMMAND_LONG":
            result = mavlink2.MAV_RESULT_ACCEPTED
            if msg.command == mavlink2.MAV_CMD_DO_SET_MODE:
                mode = px4.custom_mode(int(msg.param2), int(msg.param3))
                if mode == OFFBOARD and self.t - s.last_setpoint_t > 0.5:
                    result = mavlink2.MAV_RESULT_DENIED  # PX4: no offboard signal
                else:
                    s.custom_mode = mode
            elif msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                s.armed = msg.param1 == 1.0
            elif msg.command == mavlink2.MAV_CMD_NAV_LAND:
                s.custom_mode = AUTO_LAND
            self.mav.command_ack_send(msg.command, result)

    def _step(self) -> None:
        s = self.state
        self.t += self.dt
        self._step_count += 1
        n = self._step_count
        if s.custom_mode == OFFBOARD and self.t - s.last_setpoint_t > 1.0:
            s.custom_mode = AUTO_LOITER  # offboard loss -> Hold
        if s.custom_mode == AUTO_LAND and s.armed:
            s.velocity_ned = np.array([0.0, 0.0, 0.7])
        elif s.custom_mode != OFFBOARD:
            s.velocity_ned = np.zeros(3)
        if s.armed:
            s.position_ned = s.position_ned + s.velocity_ned * self.dt
        if s.position_ned[2] >= 0.0:
            s.position_ned[2] = 0.0
            if s.custom_mode == AUTO_LAND and s.armed and self.t > 0.5:
                s.armed = False
        ms = int(round(self.t * 1000))
        self.mav.attitude_send(ms, 0.0, 0.0, s.yaw_ned, 0.0, 0.0, 0.0)
        if n % 2 == 0:
            p, v = s.position_ned, s.velocity_ned
            self.mav.local_position_ned_send(ms, *map(float, p), *map(float, v))
        self._send_status(estimator=n % 50 == 0, heartbeat=n % 100 == 0)

    def _send_status(self, estimator: bool, heartbeat: bool) -> None:
        """ESTIMATOR_STATUS and / or HEARTBEAT (arming and mode) of the present state."""
        s = self.state
        if estimator:
            self.mav.estimator_status_send(int(self.t * 1e6), self.estimator_flags,
                                           0, 0, 0, 0, 0, 0, 0, 0)
        if heartbeat and self.heartbeats:
            base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if s.armed else 0
            self.mav.heartbeat_send(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                    base, s.custom_mode, mavlink2.MAV_STATE_ACTIVE)


def wait_for(predicate: Callable[[], bool], timeout_s: float = 15.0) -> bool:
    """Poll `predicate` (wall clock) until it holds or `timeout_s` passed."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def lockstep_clock(holder: dict[str, FakePx4]) -> Callable[[], float]:
    """The adapter's clock under lockstep: the fake PX4's simulated time (0 before it runs)."""
    def clock() -> float:
        peer = holder.get("peer")
        return peer.sim_time() if peer is not None else 0.0
    return clock


def take_off(vehicle: Vehicle, altitude: float = 2.0, timeout_s: float = 15.0) -> None:
    """Ask for a take-off and wait (wall clock) until the vehicle holds."""
    vehicle.takeoff(altitude)
    error = getattr(vehicle, "error", None)
    assert wait_for(lambda: vehicle.state().mode is FlightMode.HOLD, timeout_s), error
