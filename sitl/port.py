"""What sitl needs from a simulator: the motor and IMU port PX4 plugs into, and the clock.

sitl never imports fan_sim. The bridge and the session type against `SimulatorPort`;
fan_sim's `World(scenario, external_motors=True)` satisfies it structurally (no base
class, no registration), and so may any other simulator. tests/sitl/test_port.py checks
that the World keeps satisfying it.

Units and frames as in fan_core.types: SI, world ENU, body FLU, quaternions (w, x, y, z)
rotating body vectors into the world frame; time is simulated time in seconds.
"""

from __future__ import annotations

from typing import Protocol

from fan_core.types import FloatArray, Pose


class ImuReading(Protocol):
    """An ideal IMU sample (the bridge adds the noise)."""

    @property
    def accel(self) -> FloatArray:
        """Specific force over the last physics step, body FLU, m/s^2 (+9.81 z at rest)."""

    @property
    def gyro(self) -> FloatArray:
        """Angular velocity, body FLU, rad/s."""

    @property
    def quaternion(self) -> FloatArray:
        """Attitude (w, x, y, z), body FLU -> world ENU."""

    @property
    def position(self) -> FloatArray:
        """World ENU, m."""

    @property
    def velocity(self) -> FloatArray:
        """World ENU, m/s."""


class RunSection(Protocol):
    @property
    def seed(self) -> int:
        """The scenario's seed: the bridge's sensor noise is drawn from it."""


class VehicleSection(Protocol):
    """How the in-process vehicle of the scenario flies; PX4 is asked to fly the same."""

    @property
    def takeoff_speed_mps(self) -> float: ...

    @property
    def max_speed_mps(self) -> float: ...

    @property
    def command_timeout_s(self) -> float: ...


class ScenarioView(Protocol):
    @property
    def scenario(self) -> RunSection: ...

    @property
    def vehicle(self) -> VehicleSection: ...


class SimulatorPort(Protocol):
    """A physics simulation whose quadrotor's motors PX4 drives (lockstep: the caller
    decides when time advances, one `step()` of `physics_dt` at a time)."""

    @property
    def external_motors(self) -> bool:
        """True when the motors take `set_motor_commands` (not an in-process controller)."""

    @property
    def time(self) -> float:
        """Simulated time, s (0 after `reset()`)."""

    @property
    def physics_dt(self) -> float:
        """Seconds per `step()`."""

    @property
    def scenario(self) -> ScenarioView:
        """The scenario's seed and vehicle limits."""

    def step(self) -> None:
        """Advance one physics step."""

    def reset(self) -> None:
        """Back to the scenario's start (t = 0), vehicle on the ground."""

    def set_motor_commands(self, commands: FloatArray) -> None:
        """Motors 1..4 (PX4's numbering, none_iris), each in [0, 1], until the next call."""

    def imu(self) -> ImuReading:
        """The vehicle's IMU now."""

    def vehicle_pose(self) -> Pose:
        """The vehicle's body pose in the world (ENU)."""
