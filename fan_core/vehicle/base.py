"""The interface every vehicle adapter implements (in-process sim, PX4 over MAVLink).

Requests are non-blocking: they change what the vehicle is asked to do and return.
The caller watches `state().mode` to learn when a request has taken effect, so the
same follower code works whether time advances in a simulator loop (in-process),
in PX4's lockstep, or on the wall clock of real hardware.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from fan_core.types import VehicleState, VelocityCommand


class VehicleError(RuntimeError):
    """A vehicle refused a request or lost its link; the message says which and why."""


class Vehicle(ABC):
    @abstractmethod
    def state(self) -> VehicleState:
        """Latest telemetry (ENU world frame, FLU body)."""

    @abstractmethod
    def takeoff(self, altitude_m: float) -> None:
        """Arm and climb to `altitude_m` above the take-off point, then hold (mode HOLD)."""

    @abstractmethod
    def send_velocity(self, command: VelocityCommand) -> None:
        """Fly the given ENU velocity and yaw (mode VELOCITY) until the next command.

        Adapters keep the last command alive (PX4 needs a setpoint stream); a command
        older than the adapter's timeout is replaced by a hover.
        """

    @abstractmethod
    def hold(self) -> None:
        """Stop and hover where the vehicle is (mode HOLD)."""

    @abstractmethod
    def land(self) -> None:
        """Descend and disarm on touchdown (mode LANDING, then LANDED)."""

    def close(self) -> None:  # noqa: B027 - optional hook, most adapters need none
        """Release links and threads. Safe to call twice."""

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
