"""Shared pieces of the realism tests."""

from __future__ import annotations

import math

from fan_core.types import FlightMode, VehicleState, VelocityCommand
from fan_core.vehicle.base import Vehicle


class FakeWorld:
    """Simulated time alone, stepped as World.step_until steps it: to the last physics
    step not after t."""

    def __init__(self, physics_dt: float = 0.004) -> None:
        self.physics_dt = physics_dt
        self.steps = 0

    @property
    def time(self) -> float:
        return self.steps * self.physics_dt

    def step_until(self, t: float) -> None:
        self.steps = max(self.steps, int(math.floor(t / self.physics_dt + 1e-6)))


class RecordingVehicle(Vehicle):
    """A vehicle at a given state that records when (world time) each request arrives."""

    def __init__(self, world: FakeWorld | object, state: VehicleState) -> None:
        self.world = world
        self._state = state
        self.commands: list[tuple[float, VelocityCommand]] = []
        self.requests: list[tuple[float, str]] = []

    def state(self) -> VehicleState:
        t = float(self.world.time)  # type: ignore[attr-defined]
        return VehicleState(t, self._state.position.copy(), self._state.velocity.copy(),
                            self._state.quaternion.copy(), self._state.mode)

    def takeoff(self, altitude_m: float) -> None:
        self.requests.append((self.world.time, "takeoff"))  # type: ignore[attr-defined]

    def send_velocity(self, command: VelocityCommand) -> None:
        self.commands.append((self.world.time, command))  # type: ignore[attr-defined]

    def hold(self) -> None:
        self.requests.append((self.world.time, "hold"))  # type: ignore[attr-defined]

    def land(self) -> None:
        self.requests.append((self.world.time, "land"))  # type: ignore[attr-defined]


HOVER = FlightMode.HOLD
