"""The interface every vehicle adapter implements, and the contract they all keep.

Adapters: the in-process simulated quadrotor (fan_sim.vehicle.SimVehicle), PX4 over
MAVLink (MavlinkVehicle: PX4 SITL in lockstep or real hardware) and the point-mass
KinematicVehicle. tests/test_vehicle_contract.py checks each of them against this text.

Requests are non-blocking: they change what the vehicle is asked to do and return.
The caller watches `state().mode` to learn when a request has taken effect, so the
same follower code works whether time advances in a simulator loop (in-process),
in PX4's lockstep, or on the wall clock of real hardware.

The contract
- Clock: `state().timestamp` and every timeout are in the vehicle's clock (simulated
  time in simulation and under PX4 lockstep, the autopilot's clock on hardware).
- On the ground (DISARMED, LANDED): `takeoff()` arms and climbs; `send_velocity()` and
  `hold()` raise VehicleError (nothing to command); `land()` does nothing.
- Taking off (TAKEOFF): the climb ends in HOLD within the adapter's tolerance of the
  requested altitude above the take-off point; velocity commands are ignored until then;
  `land()` cancels the take-off (or lands, once airborne).
- In the air (HOLD, VELOCITY): `send_velocity()` flies the command (mode VELOCITY) and
  `hold()` stops and hovers where the vehicle is (mode HOLD).
- Stale command: a velocity command older than the adapter's `command_timeout_s` (0.5 s
  by default) becomes a hover where the vehicle is then; the mode reads HOLD, and the
  next command resumes VELOCITY.
- Planned command: a command with a `plan` flies `command.velocity_at(elapsed)` (the
  plan's velocities, interpolated, from when the command arrived); it becomes stale
  `command_timeout_s` after the plan's end. A plan longer than MAX_PLAN_S is refused.
- Non-finite command: a NaN or infinite velocity component, yaw, yaw rate or plan value
  is refused with VehicleError naming the field (`check_command`); nothing changes, the
  vehicle keeps flying its last valid setpoint (or holding).
- Landing (LANDING): descends and disarms on touchdown (LANDED, or DISARMED where the
  autopilot does not say); velocity commands are ignored; `hold()` aborts the landing.
- Telemetry samples: `states_since(t)` gives the states reported after `t`, oldest first
  (the MAVLink adapter keeps every attitude and position message's; the others none), for
  the pose at a frame's capture time.
- Link loss (adapters with a link): no HEARTBEAT for the adapter's timeout -> FAILSAFE;
  the adapter stops commanding and the autopilot's own failsafe acts. FAILSAFE is latched
  until an explicit `hold()`, `takeoff()` or `land()`; velocity commands are ignored.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from fan_core.types import VehicleState, VelocityCommand


class VehicleError(RuntimeError):
    """A vehicle refused a request or lost its link; the message says which and why."""


def check_command(command: VelocityCommand) -> None:
    """Raise VehicleError naming the first field of `command` that is not a finite number.

    Every adapter calls this before a command can replace its last valid setpoint.
    """
    try:
        velocity = np.asarray(command.velocity, dtype=float)
    except (TypeError, ValueError) as exc:
        raise VehicleError(f"velocity command refused: velocity must be 3 numbers (ENU m/s), "
                           f"got {command.velocity!r}") from exc
    if velocity.shape != (3,):
        raise VehicleError(f"velocity command refused: velocity must be 3 numbers (ENU m/s), "
                           f"got shape {velocity.shape}")
    for i, axis in enumerate("xyz"):
        if not math.isfinite(velocity[i]):
            raise VehicleError(f"velocity command refused: velocity[{i}] ({axis}, ENU m/s) is "
                               f"{velocity[i]}; it must be finite (the last valid setpoint "
                               f"stays)")
    _check_plan(command)
    for name, value in (("yaw", command.yaw), ("yaw_rate", command.yaw_rate)):
        if value is None and name == "yaw":
            continue
        if not _finite_number(value):
            raise VehicleError(f"velocity command refused: {name} is {value!r}; it must be a "
                               f"finite number in rad{'/s' if name == 'yaw_rate' else ''} "
                               f"(the last valid setpoint stays)")


MAX_PLAN_S = 5.0  # a command flies by itself for at most this long (s)


def _finite_number(value: object) -> bool:
    return isinstance(value, (int, float, np.floating, np.integer)) \
        and math.isfinite(float(value))


def _check_plan(command: VelocityCommand) -> None:
    if command.plan is None:
        return
    step = command.plan_step_s
    if not _finite_number(step) or step <= 0.0:
        raise VehicleError(f"velocity command refused: plan_step_s is {step!r}; it must be a "
                           f"finite number of seconds > 0 (the last valid setpoint stays)")
    try:
        plan = np.asarray(command.plan, dtype=float)
    except (TypeError, ValueError) as exc:
        raise VehicleError(f"velocity command refused: plan must be (n, 3) numbers (ENU "
                           f"m/s), got {command.plan!r}") from exc
    if plan.ndim != 2 or plan.shape[1] != 3:
        raise VehicleError(f"velocity command refused: plan must be (n, 3) numbers (ENU "
                           f"m/s), got shape {plan.shape}")
    if len(plan) * step > MAX_PLAN_S + 1e-9:
        raise VehicleError(f"velocity command refused: the plan is {len(plan) * step:.2f} s "
                           f"long ({len(plan)} x {step} s); at most {MAX_PLAN_S:g} s (send "
                           f"a new command before then)")
    bad = np.argwhere(~np.isfinite(plan))
    if len(bad):
        i, j = (int(x) for x in bad[0])
        raise VehicleError(f"velocity command refused: plan[{i}][{j}] ({'xyz'[j]}, ENU "
                           f"m/s) is {plan[i, j]}; it must be finite (the last valid "
                           f"setpoint stays)")


class Vehicle(ABC):
    @abstractmethod
    def state(self) -> VehicleState:
        """Latest telemetry (ENU world frame, FLU body), stamped in the vehicle's clock.

        Never blocks for long; before any telemetry (a link not yet up) it is the
        adapter's initial state, mode DISARMED.
        """

    def states_since(self, t: float) -> list[VehicleState]:
        """The telemetry samples stamped after `t` (vehicle clock), oldest first: what the
        vehicle reported between two reads, so that the pose at a frame's capture time is
        interpolated between samples a telemetry period apart, not between two reads a
        perception period apart. An adapter without a telemetry stream (its state is exact
        whenever it is read) keeps none: the reads are all there is."""
        return []

    @abstractmethod
    def takeoff(self, altitude_m: float) -> None:
        """Arm and climb to `altitude_m` above the take-off point, then hold (mode HOLD).

        `altitude_m` must be finite and > 0 (adapters may cap it, e.g. at a geofence
        ceiling), else VehicleError. In the air it changes the held altitude.
        """

    @abstractmethod
    def send_velocity(self, command: VelocityCommand) -> None:
        """Fly the given ENU velocity and yaw (mode VELOCITY) until the next command.

        Adapters keep the last command alive (PX4 needs a setpoint stream); a command
        older than the adapter's timeout is replaced by a hover (mode HOLD). Refused with
        VehicleError on the ground or when a field is not finite; ignored while taking
        off, landing or in FAILSAFE.
        """

    @abstractmethod
    def hold(self) -> None:
        """Stop and hover where the vehicle is (mode HOLD). VehicleError on the ground."""

    @abstractmethod
    def land(self) -> None:
        """Descend and disarm on touchdown (mode LANDING, then LANDED). On the ground:
        nothing to do."""

    def close(self) -> None:  # noqa: B027 - optional hook, most adapters need none
        """Release links and threads. Safe to call twice."""

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
