"""A stand-in for PX4 between `fan sim --no-px4` and fan's MAVLink adapter, so that CI
flies the hardware path end to end without a PX4 build.

To `fan sim` it is PX4's simulator_mavlink: a TCP client of the simulator port that
answers every HIL_SENSOR with HIL_ACTUATOR_CONTROLS (lockstep). The motor commands come
from fan_sim's PX4-style cascaded controller (velocity -> attitude -> rates -> motors,
fan_sim.vehicle.controller) flying the HIL_STATE_QUATERNION ground truth the bridge sends
at 50 Hz, with the gyro of each HIL_SENSOR.

To the adapter it is PX4's onboard MAVLink (the scripted `FakePx4`'s protocol: modes,
arming, offboard that needs a setpoint stream, Hold after 1 s without setpoints, land
and disarm on touchdown), with telemetry from the same ground truth: HEARTBEAT 1 Hz,
ATTITUDE and LOCAL_POSITION_NED (origin where it first saw the vehicle, as PX4's EKF
origin is) at 50 Hz as each ground-truth state arrives, stamped with its time,
ESTIMATOR_STATUS 2 Hz; the clock is the simulator's (PX4's time since the first sensors).

What it is not: an estimator (telemetry is the truth, rounded as MAVLink carries it) or
PX4's position controller (Hold and Land are a proportional position loop here).
"""

from __future__ import annotations

import select
import socket
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from fan_core.geometry import quat_to_euler, quat_to_yaw
from fan_core.vehicle.frames import (
    enu_to_ned,
    frd_to_flu,
    ned_to_enu,
    quat_ned_frd_to_enu_flu,
    yaw_ned_to_enu,
)
from fan_sim.vehicle.controller import CascadedController, ControllerGains
from fan_sim.vehicle.params import QuadParams
from sitl.sensors import GeoReference
from tests.fan_core.vehicle.fake_px4 import AUTO_LAND, AUTO_LOITER, OFFBOARD, FakePx4

_HOLD_GAIN = 1.0  # 1/s: Hold and Land fly back to their point with this gain
_HOLD_SPEED_MPS = 1.0
_LAND_SPEED_MPS = 0.7
_TOUCHDOWN_M = 0.08  # this close to where it started: on the ground


class _TcpOut:
    """pymavlink's output file for the simulator connection."""

    def __init__(self) -> None:
        self.sock: socket.socket | None = None

    def write(self, data: bytes) -> None:
        if self.sock is not None:
            self.sock.sendall(data)


class StandInAutopilot(FakePx4):
    """Connects to `fan sim`'s simulator port and sends the adapter on `adapter_port`
    its telemetry (see the module docstring). `params`: the scenario's quadrotor."""

    def __init__(self, adapter_port: int, simulator_port: int, params: QuadParams,
                 geo: GeoReference | None = None, connect_timeout_s: float = 60.0) -> None:
        # Everything the I/O thread uses exists before FakePx4 starts it.
        self.simulator_port = simulator_port
        self.connect_timeout_s = connect_timeout_s
        self.geo = geo or GeoReference()
        self.controller = CascadedController(params, ControllerGains())
        self.sensors = 0
        self.error: str | None = None
        self._out = _TcpOut()
        self._sim = mavlink2.MAVLink(self._out, srcSystem=1, srcComponent=1)
        self._t0_usec: int | None = None
        self._last_usec: int | None = None
        self._truth: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # pos, vel, q
        self._euler = (0.0, 0.0, 0.0)  # roll, pitch, yaw (FRD in NED), as ATTITUDE has them
        self._origin: np.ndarray | None = None
        self._hold: np.ndarray | None = None
        self._held_mode: tuple[bool, int] | None = None
        super().__init__(adapter_port)

    # -- the I/O thread ------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._connect()
            assert self._out.sock is not None
            while not self._stop.is_set():
                self._receive()  # the adapter's datagrams (FakePx4's handling)
                ready, _, _ = select.select([self._out.sock], [], [], 0.002)
                if ready:
                    data = self._out.sock.recv(65536)
                    if not data:
                        return  # fan sim closed the connection
                    for msg in self._sim.parse_buffer(data) or ():
                        self._on_simulator(msg)
        except OSError as exc:
            self.error = f"simulator connection: {exc}"
        finally:
            if self._out.sock is not None:
                self._out.sock.close()

    def _connect(self) -> None:
        deadline = time.monotonic() + self.connect_timeout_s
        while not self._stop.is_set():
            try:
                self._out.sock = socket.create_connection(("127.0.0.1", self.simulator_port),
                                                          timeout=1.0)
                self._out.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)

    def _on_simulator(self, msg: mavlink2.MAVLink_message) -> None:
        kind = msg.get_type()
        if kind == "HIL_STATE_QUATERNION":
            self._truth = self._state_enu(msg)
            self._euler = quat_to_euler(msg.attitude_quaternion)
            if self._origin is None:
                self._origin = self._truth[0].copy()
            if self._t0_usec is not None:
                with self._lock:
                    self._send_state(int(msg.time_usec))
        elif kind == "HIL_SENSOR":
            with self._lock:
                controls = self._control(msg)
            self._sim.hil_actuator_controls_send(
                msg.time_usec, [*controls, *([0.0] * 12)],
                mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.state.armed else 0, 1)
            self.sensors += 1

    # -- flight ------------------------------------------------------------------------
    def _control(self, sensor: mavlink2.MAVLink_message) -> list[float]:
        """Advance the clock to the sensors' time, run the mode logic, send telemetry and
        return the motor commands that answer these sensors."""
        usec = int(sensor.time_usec)
        if self._t0_usec is None:
            self._t0_usec = usec
        dt = 0.0 if self._last_usec is None else (usec - self._last_usec) * 1e-6
        self._last_usec = usec
        self.t = (usec - self._t0_usec) * 1e-6
        self._step_count += 1
        if self._truth is None or self._origin is None:
            return [0.0] * 4
        position, velocity, quaternion = self._truth
        self._status()
        s = self.state
        if s.custom_mode == OFFBOARD and self.t - s.last_setpoint_t > 1.0:
            s.custom_mode = AUTO_LOITER  # offboard loss -> Hold
        if not s.armed:
            self.controller.reset()
            return [0.0] * 4
        if s.custom_mode == OFFBOARD:
            self._held_mode = None
            setpoint = ned_to_enu(np.asarray(s.velocity_ned, dtype=float))
            yaw = yaw_ned_to_enu(s.yaw_ned)
        else:
            setpoint, yaw = self._hold_or_land(position, quaternion)
        gyro = frd_to_flu(np.array([sensor.xgyro, sensor.ygyro, sensor.zgyro]))
        motors = self.controller.update(
            max(dt, 1e-4), tuple(quaternion.tolist()), tuple(velocity.tolist()),
            tuple(gyro.tolist()), tuple(setpoint.tolist()), yaw)  # type: ignore[arg-type]
        return [float(m) for m in motors]

    def _hold_or_land(self, position: np.ndarray, quaternion: np.ndarray
                      ) -> tuple[np.ndarray, float]:
        """Hold where the mode began (Land: descend there, disarm on touchdown)."""
        s = self.state
        mode = (s.armed, s.custom_mode)
        if self._held_mode != mode or self._hold is None:
            self._held_mode, self._hold = mode, position.copy()
        error = self._hold - position
        setpoint = np.clip(_HOLD_GAIN * error, -_HOLD_SPEED_MPS, _HOLD_SPEED_MPS)
        if s.custom_mode == AUTO_LAND:
            setpoint[2] = -_LAND_SPEED_MPS
            assert self._origin is not None
            if position[2] - self._origin[2] < _TOUCHDOWN_M and self.t > 0.5:
                s.armed = False
        return setpoint, quat_to_yaw(quaternion)

    def _step(self) -> None:
        """Time is the simulator's here: FakePx4's own clock does not run."""

    def _send_state(self, usec: int) -> None:
        """ATTITUDE and LOCAL_POSITION_NED of the ground truth just received, stamped with
        its own time (as PX4 stamps its estimate): 50 Hz, the bridge's state rate."""
        assert self._truth is not None and self._origin is not None
        assert self._t0_usec is not None
        position, velocity, _ = self._truth
        p, v = enu_to_ned(position - self._origin), enu_to_ned(velocity)
        ms = int(round((usec - self._t0_usec) * 1e-3))
        self.mav.attitude_send(ms, *self._euler, 0.0, 0.0, 0.0)
        self.mav.local_position_ned_send(ms, *map(float, p), *map(float, v))

    def _status(self) -> None:
        """ESTIMATOR_STATUS at 2 Hz and HEARTBEAT at 1 Hz of PX4's 250 Hz sensor ticks."""
        n = self._step_count
        self._send_status(estimator=n % 125 == 0, heartbeat=n % 250 == 0)

    def _state_enu(self, msg: mavlink2.MAVLink_message
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (world ENU, m), velocity (ENU, m/s) and attitude (body FLU -> ENU,
        w x y z) from HIL_STATE_QUATERNION, undoing the bridge's geodetics."""
        position = self.geo.local(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        velocity = ned_to_enu(np.array([msg.vx, msg.vy, msg.vz], dtype=float) * 0.01)
        quaternion = quat_ned_frd_to_enu_flu(np.asarray(msg.attitude_quaternion, dtype=float))
        return position, velocity, np.asarray(quaternion, dtype=float)
