"""A point-mass vehicle: flies commanded velocities through a first-order lag.

For testing follower logic and dry-running a live camera set-up without a simulator
or an autopilot. Advance it by hand with `step(dt)` (time is then its own), or let
`start_realtime()` step it on the wall clock from a thread.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from fan_core.types import FlightMode, VehicleState, VelocityCommand
from fan_core.vehicle.base import Vehicle, VehicleError, check_command

ON_GROUND = (FlightMode.DISARMED, FlightMode.LANDED)
# Velocity commands are flown from these modes only (TAKEOFF and LANDING end by
# themselves, FAILSAFE by an explicit request).
COMMANDABLE = (FlightMode.HOLD, FlightMode.VELOCITY)


class KinematicVehicle(Vehicle):
    def __init__(self, response_time_s: float = 0.15, climb_gain: float = 1.5,
                 land_speed_mps: float = 1.0, command_timeout_s: float = 0.5) -> None:
        self.response_time_s = response_time_s
        self.climb_gain = climb_gain
        self.land_speed_mps = land_speed_mps
        self.command_timeout_s = command_timeout_s
        self.time = 0.0
        self.position = np.zeros(3)
        self.velocity = np.zeros(3)
        self.mode = FlightMode.DISARMED
        self.commands: list[VelocityCommand] = []
        self._command_time = 0.0
        self._command: VelocityCommand | None = None
        self._altitude = 0.0
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._running = threading.Event()

    def state(self) -> VehicleState:
        with self._lock:
            return VehicleState(self.time, self.position.copy(), self.velocity.copy(),
                                np.array([1.0, 0.0, 0.0, 0.0]), self.mode)

    def takeoff(self, altitude_m: float) -> None:
        if not altitude_m > 0.0 or not np.isfinite(altitude_m):
            raise VehicleError(f"takeoff altitude {altitude_m} m: must be a finite number > 0")
        with self._lock:
            self.mode, self._altitude = FlightMode.TAKEOFF, float(altitude_m)

    def send_velocity(self, command: VelocityCommand) -> None:
        check_command(command)
        with self._lock:
            if self.mode in ON_GROUND:
                raise VehicleError("send_velocity refused: the vehicle is on the ground; "
                                   "call takeoff(altitude_m) first")
            if self.mode not in COMMANDABLE:
                return
            self.mode = FlightMode.VELOCITY
            self._command, self._command_time = command, self.time
            self.commands.append(command)

    def hold(self) -> None:
        with self._lock:
            if self.mode in ON_GROUND:
                raise VehicleError("hold refused: the vehicle is on the ground; call "
                                   "takeoff(altitude_m) first")
            self.mode = FlightMode.HOLD

    def land(self) -> None:
        with self._lock:
            if self.mode not in ON_GROUND:
                self.mode = FlightMode.LANDING

    def step(self, dt: float) -> None:
        with self._lock:
            target = self._target_velocity()
            self.velocity += (target - self.velocity) * min(dt / self.response_time_s, 1.0)
            self.position += self.velocity * dt
            if self.mode is FlightMode.LANDING and self.position[2] <= 0.0:
                self.position[2], self.velocity[:] = 0.0, 0.0
                self.mode = FlightMode.LANDED
            self.time += dt

    def _target_velocity(self) -> np.ndarray:
        if self.mode is FlightMode.TAKEOFF:
            error = self._altitude - self.position[2]
            if abs(error) < 0.02:
                self.mode = FlightMode.HOLD
            return np.array([0.0, 0.0, self.climb_gain * error])
        if self.mode is FlightMode.LANDING:
            return np.array([0.0, 0.0, -self.land_speed_mps])
        if self.mode is FlightMode.VELOCITY:
            elapsed = self.time - self._command_time
            if self._command is None or elapsed > self.command_timeout_s + self._command.plan_s:
                self.mode = FlightMode.HOLD  # a stale command becomes a hover
                return np.zeros(3)
            return self._command.velocity_at(elapsed)
        return np.zeros(3)

    def start_realtime(self, rate_hz: float = 200.0) -> KinematicVehicle:
        """Step on the wall clock from a daemon thread until `close()`."""
        def loop() -> None:
            dt, last = 1.0 / rate_hz, time.monotonic()
            while self._running.is_set():
                time.sleep(dt)
                now = time.monotonic()
                self.step(now - last)
                last = now

        self._running.set()
        self._thread = threading.Thread(target=loop, name="kinematic-vehicle", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
