"""The in-process simulated vehicle: fan_core's Vehicle interface on the MuJoCo quadrotor.

Requests only change the flight mode and setpoints; the World calls `control_step`
at the control rate, which turns the mode into a velocity setpoint (position hold,
take-off climb, landing descent or the follower's command) and runs the cascaded
controller. Like the PX4 adapter, the vehicle's clock is simulated time.

Modes: DISARMED -> takeoff() -> TAKEOFF -> (altitude reached) HOLD -> send_velocity()
-> VELOCITY; hold() -> HOLD; land() -> LANDING -> (touchdown) LANDED (disarmed).
A VELOCITY command flies its plan, if it has one (`VelocityCommand.velocity_at`), and
`command_timeout_s` after its end (after its arrival without a plan) is replaced by a
hover at the spot where it expired (mode HOLD; the next command resumes VELOCITY). It
keeps the `Vehicle` contract of fan_core/vehicle/base.py; it has no link, so it never
goes FAILSAFE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from fan_core.geometry import quat_to_yaw
from fan_core.types import FlightMode, FloatArray, VehicleState, VelocityCommand
from fan_core.vehicle.base import Vehicle, VehicleError, check_command
from fan_sim.vehicle.controller import CascadedController, ControllerGains
from fan_sim.vehicle.params import VEHICLE_BODY, QuadParams

AIRBORNE = (FlightMode.TAKEOFF, FlightMode.HOLD, FlightMode.VELOCITY, FlightMode.LANDING)
COMMANDABLE = (FlightMode.HOLD, FlightMode.VELOCITY)  # TAKEOFF and LANDING end by themselves


@dataclass(frozen=True)
class VehicleLimits:
    max_speed_mps: float = 5.0
    max_tilt_deg: float = 35.0
    takeoff_speed_mps: float = 1.5
    land_speed_mps: float = 0.7
    command_timeout_s: float = 0.5
    hold_speed_mps: float = 2.0  # position hold never flies faster than this
    position_gain: float = 1.0  # 1/s, position error -> velocity (PX4 MPC_XY_P ~ 0.95)
    reached_tolerance_m: float = 0.05


class SimVehicle(Vehicle):
    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        limits: VehicleLimits | None = None,
        gains: ControllerGains | None = None,
    ) -> None:
        self._model = model
        self._data = data
        joint = model.body(VEHICLE_BODY).jntadr[0]
        if joint < 0 or model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"body {VEHICLE_BODY!r} needs a free joint (scenes/quadrotor.xml)")
        self._qa = int(model.jnt_qposadr[joint])
        self._va = int(model.jnt_dofadr[joint])
        self.limits = limits or VehicleLimits()
        self.params = QuadParams.from_model(model)
        base_gains = gains or ControllerGains()
        self.controller = CascadedController(
            self.params,
            ControllerGains(**{**base_gains.__dict__,
                               "max_tilt_rad": math.radians(self.limits.max_tilt_deg)}),
        )
        self._ground_z = 0.0
        self.reset()

    # ------------------------------------------------------------------ lifecycle
    def reset(self) -> None:
        """Disarmed on the ground where the World placed it."""
        self._mode = FlightMode.DISARMED
        self.controller.reset()
        px, py, pz = self._data.qpos[self._qa:self._qa + 3].tolist()
        self._ground_z = pz
        self._hold = (px, py, pz)
        self._yaw_sp = self._current_yaw()
        self._vel_sp = (0.0, 0.0, 0.0)
        self._yaw_cmd: float | None = None
        self._yaw_rate_cmd = 0.0
        self._cmd_time = -math.inf
        self._planned: VelocityCommand | None = None  # the last command, when it has a plan
        self._takeoff_z = pz
        self._landed_since: float | None = None
        self._data.ctrl[:] = 0.0

    def start_airborne(self) -> None:
        """Armed and holding where the vehicle is now (after a teleport), with the motors
        at hover so the first control steps start from equilibrium."""
        self.controller.reset()
        self._ground_z = float(self._model.body_pos[self._model.body(VEHICLE_BODY).id][2])
        self._hold = tuple(self._data.qpos[self._qa:self._qa + 3].tolist())  # type: ignore[assignment]
        self._yaw_sp = self._current_yaw()
        self._mode = FlightMode.HOLD
        self._data.ctrl[:] = self.params.hover_command
        self._data.act[:] = self.params.hover_command

    # ------------------------------------------------------------------ interface
    def state(self) -> VehicleState:
        d = self._data
        return VehicleState(
            timestamp=float(d.time),
            position=d.qpos[self._qa:self._qa + 3].copy(),
            velocity=d.qvel[self._va:self._va + 3].copy(),
            quaternion=d.qpos[self._qa + 3:self._qa + 7].copy(),
            mode=self._mode,
        )

    @property
    def mode(self) -> FlightMode:
        return self._mode

    def takeoff(self, altitude_m: float) -> None:
        if not altitude_m > 0.0 or not math.isfinite(altitude_m):
            raise VehicleError(f"takeoff altitude must be a finite number > 0 m, got {altitude_m}")
        px, py, _ = self._data.qpos[self._qa:self._qa + 3].tolist()
        if self._mode in (FlightMode.DISARMED, FlightMode.LANDED):
            self.controller.reset()
            self._yaw_sp = self._current_yaw()
            self._ground_z = float(self._data.qpos[self._qa + 2])
        self._hold = (px, py, self._ground_z)
        self._takeoff_z = self._ground_z + altitude_m
        self._mode = FlightMode.TAKEOFF

    def send_velocity(self, command: VelocityCommand) -> None:
        check_command(command)
        if self._mode not in AIRBORNE:
            raise VehicleError(f"velocity command refused in mode {self._mode.value}: the "
                               f"vehicle is on the ground; take off first (takeoff(altitude_m)) "
                               f"and wait for HOLD")
        if self._mode not in COMMANDABLE:
            return  # taking off or landing: that ends first
        self._vel_sp = self._clamped(np.asarray(command.velocity, dtype=float).reshape(3))
        self._planned = command if command.plan is not None else None
        self._yaw_cmd = None if command.yaw is None else float(command.yaw)
        self._yaw_rate_cmd = float(command.yaw_rate)
        self._cmd_time = float(self._data.time)
        self._mode = FlightMode.VELOCITY

    def _clamped(self, v: FloatArray) -> tuple[float, float, float]:
        speed = float(np.linalg.norm(v))
        vmax = self.limits.max_speed_mps
        if speed > vmax:
            v = v * (vmax / speed)
        return (float(v[0]), float(v[1]), float(v[2]))

    def hold(self) -> None:
        if self._mode not in AIRBORNE:
            raise VehicleError(f"hold refused in mode {self._mode.value}: the vehicle is "
                               f"on the ground; call takeoff(altitude_m) first")
        self._hold = tuple(self._data.qpos[self._qa:self._qa + 3].tolist())  # type: ignore[assignment]
        self._yaw_sp = self._current_yaw()
        self._mode = FlightMode.HOLD

    def land(self) -> None:
        if self._mode not in AIRBORNE:
            return  # already on the ground: nothing to do
        self._hold = tuple(self._data.qpos[self._qa:self._qa + 3].tolist())  # type: ignore[assignment]
        self._landed_since = None
        self._mode = FlightMode.LANDING

    # ------------------------------------------------------------------ control
    def control_step(self, dt: float) -> None:
        """Called by the World at the control rate: mode logic + controller -> ctrl."""
        d = self._data
        mode = self._mode
        if mode is FlightMode.DISARMED or mode is FlightMode.LANDED:
            return
        qa, va = self._qa, self._va
        px, py, pz, qw, qx, qy, qz = d.qpos[qa:qa + 7].tolist()
        vx, vy, vz, wx, wy, wz = d.qvel[va:va + 6].tolist()
        t = d.time
        lim = self.limits
        yaw_ff = 0.0
        plan_s = 0.0 if self._planned is None else self._planned.plan_s
        if mode is FlightMode.VELOCITY and t - self._cmd_time > lim.command_timeout_s + plan_s:
            # The stream stopped: hover where it did (HOLD, as every adapter reports it).
            self._hold = (px, py, pz)
            self._yaw_sp = quat_to_yaw((qw, qx, qy, qz))
            self._mode = mode = FlightMode.HOLD
        if mode is FlightMode.VELOCITY:
            sp = self._vel_sp if self._planned is None else \
                self._clamped(self._planned.velocity_at(t - self._cmd_time))
            if self._yaw_cmd is not None:
                self._yaw_sp = self._yaw_cmd
            else:
                yaw_ff = self._yaw_rate_cmd
                yaw = quat_to_yaw((qw, qx, qy, qz))
                # Integrate the heading setpoint, kept near the real heading so a
                # saturated yaw never winds up.
                err = (self._yaw_sp + yaw_ff * dt - yaw + math.pi) % (2 * math.pi) - math.pi
                self._yaw_sp = yaw + _clamp(err, 0.5)
        elif mode is FlightMode.HOLD:
            sp = self._hold_velocity(px, py, pz, lim.hold_speed_mps, lim.hold_speed_mps)
        elif mode is FlightMode.TAKEOFF:
            hx, hy, _ = self._hold
            kp = lim.position_gain
            sp = (_clamp(kp * (hx - px), 1.0), _clamp(kp * (hy - py), 1.0),
                  _clamp(kp * (self._takeoff_z - pz), lim.takeoff_speed_mps))
            if abs(self._takeoff_z - pz) < lim.reached_tolerance_m and abs(vz) < 0.3:
                self._hold = (hx, hy, self._takeoff_z)
                self._mode = FlightMode.HOLD
        else:  # LANDING
            hx, hy, _ = self._hold
            kp = lim.position_gain
            height = pz - self._ground_z
            # Slow down over the last half metre so touchdown is gentle.
            down = lim.land_speed_mps if height > 0.5 else max(0.3, lim.land_speed_mps * height * 2)
            sp = (_clamp(kp * (hx - px), 1.0), _clamp(kp * (hy - py), 1.0), -down)
            # Touchdown: on the ground, or stopped while still commanding >= 0.3 m/s
            # down, at any height (landed on something: a tunnel's roof, a bridge's deck,
            # a target); the descent is under way within the 0.5 s this must last.
            if (height < 0.03 and abs(vz) < 0.1) or abs(vz) < 0.05:
                if self._landed_since is None:
                    self._landed_since = t
                elif t - self._landed_since > 0.5:
                    self._mode = FlightMode.LANDED
                    d.ctrl[:] = 0.0
                    return
            else:
                self._landed_since = None
        u = self.controller.update(dt, (qw, qx, qy, qz), (vx, vy, vz), (wx, wy, wz), sp,
                                   self._yaw_sp, yaw_ff)
        d.ctrl[:] = u

    def _hold_velocity(self, px: float, py: float, pz: float, vmax_xy: float, vmax_z: float
                       ) -> tuple[float, float, float]:
        hx, hy, hz = self._hold
        kp = self.limits.position_gain
        vx, vy = kp * (hx - px), kp * (hy - py)
        n = math.hypot(vx, vy)
        if n > vmax_xy:
            vx, vy = vx * vmax_xy / n, vy * vmax_xy / n
        return (vx, vy, _clamp(kp * (hz - pz), vmax_z))

    def _current_yaw(self) -> float:
        return quat_to_yaw(self._data.qpos[self._qa + 3:self._qa + 7].tolist())


def _clamp(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)
