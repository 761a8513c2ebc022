"""MuJoCo as PX4's simulator: the simulator end of PX4's simulator_mavlink module.

PX4 SITL (airframe 10016 none_iris) connects as a TCP client to port 4560 + instance.
Each physics step of the world (`step()`) then runs in lockstep with PX4:

    world.step()                          physics dt (one scenario step)
    HIL_SENSOR(time_usec = PX4 time)      every IMU tick (250 Hz), sets PX4's clock
    HIL_GPS                               every GPS tick (10 Hz)
    HIL_STATE_QUATERNION                  50 Hz, ground truth for PX4's logs
    wait for HIL_ACTUATOR_CONTROLS        once PX4 has sent its first one; bounded
    controls[0..3] -> world motors 1..4   PX4's motor numbering = the MJCF actuators

The simulator is anything that satisfies `sitl.port.SimulatorPort` (fan_sim's World does).
PX4's time is the world's simulated time plus `time_offset` (PX4 needs a clock that
never goes back, while the world may be reset to t = 0 after PX4 has warmed up).
Everything here is single-threaded: the caller's loop decides when time advances.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import time
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from fan_core.vehicle.frames import enu_to_ned, flu_to_frd, quat_enu_flu_to_ned_frd
from sitl.port import SimulatorPort
from sitl.sensors import GeoReference, NoiseModel, SensorModel

log = logging.getLogger(__name__)

SIMULATOR_BASE_PORT = 4560
# HIL_SENSOR.fields_updated: accel (0-2), gyro (3-5), mag (6-8), abs pressure (9),
# pressure altitude (11), temperature (12); no differential pressure (10).
HIL_SENSOR_FIELDS = 0x1BFF
_GPS_YAW_UNAVAILABLE = 0


class BridgeError(RuntimeError):
    """PX4 and the simulator lost each other; the message says what to check."""


@dataclass(frozen=True)
class BridgeSettings:
    instance: int = 0
    host: str = "127.0.0.1"  # where PX4 connects from; 0.0.0.0 only for a PX4 on another host
    imu_rate_hz: float = 250.0  # PX4's IMU_INTEG_RATE
    gps_rate_hz: float = 10.0
    state_rate_hz: float = 50.0
    actuator_timeout_s: float = 5.0  # wall clock: how long one lockstep step may wait for PX4
    geo: GeoReference = field(default_factory=GeoReference)
    noise: NoiseModel = field(default_factory=NoiseModel)
    seed: int = 0

    @property
    def port(self) -> int:
        return SIMULATOR_BASE_PORT + self.instance


class _Socket:
    """pymavlink writes into this; `flush()` sends one step's messages in one segment."""

    def __init__(self, conn: socket.socket) -> None:
        self.conn = conn
        self._buffer = bytearray()

    def write(self, data: bytes) -> None:
        self._buffer += data

    def flush(self) -> None:
        if self._buffer:
            self.conn.sendall(self._buffer)
            self._buffer.clear()


class Px4Bridge:
    """Serves one PX4 SITL instance from a simulator port with external motors (fan_sim:
    `World(scenario, external_motors=True)`)."""

    def __init__(self, port: SimulatorPort, settings: BridgeSettings | None = None) -> None:
        if not port.external_motors:
            raise BridgeError("the PX4 bridge drives the motors itself: build the world "
                              "with World(scenario, external_motors=True)")
        self.port = port
        self.settings = settings or BridgeSettings()
        s = self.settings
        self.sensors = SensorModel(s.geo, s.noise, s.seed)
        self.time_offset = 0.0
        self.lockstep = False  # True once PX4 has sent its first HIL_ACTUATOR_CONTROLS
        self.controls = np.zeros(4)
        self.armed = False
        self.steps = 0
        self.sensor_messages = 0
        self.actuator_messages = 0
        self.late_steps = 0  # steps whose actuator wait ran out
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._server.bind((s.host, s.port))
        except OSError as exc:
            self._server.close()
            raise BridgeError(f"cannot listen on TCP {s.host}:{s.port} for PX4 ({exc}); is "
                              f"another simulator or PX4 bridge running? Stop it or use "
                              f"another instance") from exc
        self._server.listen(1)
        self._conn: socket.socket | None = None
        self._out: _Socket | None = None
        self._mav: mavlink2.MAVLink | None = None
        dt = port.physics_dt
        self._imu_every = self._decimation(s.imu_rate_hz, dt, "imu_rate_hz")
        self._gps_every = self._decimation(s.gps_rate_hz, dt, "gps_rate_hz")
        self._state_every = self._decimation(s.state_rate_hz, dt, "state_rate_hz")
        self._last_sensor_usec = 0

    @staticmethod
    def _decimation(rate_hz: float, dt: float, name: str) -> int:
        every = round(1.0 / (rate_hz * dt))
        if every < 1 or abs(every * rate_hz * dt - 1.0) > 1e-6:
            raise BridgeError(f"{name}={rate_hz} Hz does not divide the physics rate "
                              f"{1.0 / dt:.0f} Hz; set physics_rate_hz to a multiple of it")
        return every

    # ------------------------------------------------------------------ clock

    @property
    def px4_time(self) -> float:
        """PX4's clock (s): simulated time, continuous across `rebase()`."""
        return self.port.time + self.time_offset

    def px4_clock(self) -> float:
        """`px4_time` as a callable (the MAVLink adapter's clock under lockstep)."""
        return self.px4_time

    def rebase(self) -> None:
        """Call right after `port.reset()`: PX4's clock goes on from where it was."""
        self.time_offset = self._last_sensor_usec / 1e6 - self.port.time

    # ------------------------------------------------------------------ connection

    @property
    def connected(self) -> bool:
        return self._conn is not None

    def accept(self, timeout_s: float) -> None:
        """Wait (wall clock) for PX4 to connect."""
        ready, _, _ = select.select([self._server], [], [], timeout_s)
        if not ready:
            raise BridgeError(f"PX4 did not connect to TCP port {self.settings.port} within "
                              f"{timeout_s:.0f} s; see the PX4 log in the run folder")
        conn, _ = self._server.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._conn = conn
        self._out = _Socket(conn)
        self._mav = mavlink2.MAVLink(self._out, srcSystem=1, srcComponent=51)
        self._mav.robust_parsing = True
        log.info("PX4 connected to the simulator port %d", self.settings.port)

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        self._server.close()

    # ------------------------------------------------------------------ lockstep

    def step(self) -> None:
        """One physics step in lockstep with PX4 (single-threaded; the runner calls this)."""
        if self._mav is None:
            raise BridgeError("step() before PX4 connected: call accept() first")
        self.port.set_motor_commands(self.controls)
        self.port.step()
        self.steps += 1
        if self.steps % self._imu_every:
            return
        usec = int(round(self.px4_time * 1e6))
        self._send_sensors(usec)
        if self.lockstep:
            self._wait_for_actuators(usec)
        else:
            self._read(0.0, usec)

    def _send_sensors(self, usec: int) -> None:
        assert self._mav is not None
        dt = self.port.physics_dt * self._imu_every
        imu = self.port.imu()
        reading = self.sensors.imu(imu.accel, imu.gyro, imu.quaternion, imu.position, dt)
        a, g, m = reading.accel_frd, reading.gyro_frd, reading.mag_frd
        self._mav.hil_sensor_send(
            usec, a[0], a[1], a[2], g[0], g[1], g[2], m[0], m[1], m[2],
            reading.pressure_hpa, 0.0, reading.pressure_altitude_m, reading.temperature_c,
            HIL_SENSOR_FIELDS, 0)
        self._last_sensor_usec = usec
        self.sensor_messages += 1
        if self.steps % self._gps_every == 0:
            self._send_gps(usec, imu.position, imu.velocity)
        if self.steps % self._state_every == 0:
            self._send_state(usec, imu.quaternion, imu.gyro, imu.position, imu.velocity,
                             imu.accel)
        assert self._out is not None
        try:
            self._out.flush()
        except OSError as exc:
            raise BridgeError(f"PX4 closed the simulator connection (sending failed: {exc}); "
                              f"did it crash or stop? see px4.log in the run folder") from exc

    def _send_gps(self, usec: int, position: np.ndarray, velocity: np.ndarray) -> None:
        assert self._mav is not None
        gps = self.sensors.gps(position, velocity, 1.0 / self.settings.gps_rate_hz)
        v = gps.velocity_ned
        ground_speed = math.hypot(v[0], v[1])
        cog = math.degrees(math.atan2(v[1], v[0])) % 360.0 if ground_speed > 0.2 else 0.0
        self._mav.hil_gps_send(
            usec, 3, int(round(gps.latitude_deg * 1e7)), int(round(gps.longitude_deg * 1e7)),
            int(round(gps.altitude_m * 1000)), int(gps.eph_m * 100), int(gps.epv_m * 100),
            int(round(ground_speed * 100)), int(round(v[0] * 100)), int(round(v[1] * 100)),
            int(round(v[2] * 100)), int(round(cog * 100)) if ground_speed > 0.2 else 65535,
            10, 0, _GPS_YAW_UNAVAILABLE)

    def _send_state(self, usec: int, quaternion: np.ndarray, gyro: np.ndarray,
                    position: np.ndarray, velocity: np.ndarray, accel: np.ndarray) -> None:
        assert self._mav is not None
        q = quat_enu_flu_to_ned_frd(quaternion)
        w = flu_to_frd(gyro)
        lat, lon, alt = self.settings.geo.geodetic(position)
        v = enu_to_ned(velocity)
        a_mg = flu_to_frd(accel) / 9.80665 * 1000.0
        speed_cms = int(round(float(np.linalg.norm(v)) * 100))
        self._mav.hil_state_quaternion_send(
            usec, [float(x) for x in q], w[0], w[1], w[2], int(round(lat * 1e7)),
            int(round(lon * 1e7)), int(round(alt * 1000)), int(round(v[0] * 100)),
            int(round(v[1] * 100)), int(round(v[2] * 100)), speed_cms, speed_cms,
            int(round(a_mg[0])), int(round(a_mg[1])), int(round(a_mg[2])))

    def _wait_for_actuators(self, usec: int) -> None:
        """Block until PX4 answers the sensors of time `usec` (bounded, wall clock)."""
        deadline = time.monotonic() + self.settings.actuator_timeout_s
        while not self._read(max(deadline - time.monotonic(), 0.0), usec):
            if time.monotonic() >= deadline:
                self.late_steps += 1
                if self.late_steps in (1, 10, 100) or self.late_steps % 1000 == 0:
                    log.warning("PX4 did not answer within %.1f s (%d late steps); keeping "
                                "the last motor commands", self.settings.actuator_timeout_s,
                                self.late_steps)
                return

    def _read(self, timeout_s: float, usec: int) -> bool:
        """Read what PX4 sent; True once controls answering time `usec` arrived."""
        assert self._conn is not None and self._mav is not None
        answered = False
        wait = timeout_s
        while True:
            ready, _, _ = select.select([self._conn], [], [], wait)
            if not ready:
                return answered
            data = self._conn.recv(65536)
            if not data:
                raise BridgeError("PX4 closed the simulator connection (did it crash or "
                                  "stop? see px4.log in the run folder)")
            for msg in self._mav.parse_buffer(data) or ():
                if msg.get_type() == "HIL_ACTUATOR_CONTROLS":
                    controls = np.nan_to_num(np.asarray(msg.controls[:4], dtype=float))
                    self.controls = np.clip(controls, 0.0, 1.0)
                    self.armed = bool(msg.mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
                    self.actuator_messages += 1
                    self.lockstep = True
                    # PX4 stamps controls with its clock, which our sensors set.
                    answered = answered or msg.time_usec >= usec
            wait = 0.0  # drain what is queued, then return
