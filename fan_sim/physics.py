"""The physics of a scenario: MuJoCo's model and state, stepping, the quadrotor (flown by
the in-process vehicle, or by motor commands from outside), the wind on it, its gimbal,
and the motor / IMU port PX4 plugs into (sitl.port.SimulatorPort).

Time is simulated: `step()` advances one physics step (1 / physics_rate_hz); the
in-process vehicle's controller runs every `control_decimation` steps. With
`external_motors=True` (the PX4 bridge) there is no built-in controller: the caller sets
the four motor commands with `set_motor_commands` and reads the IMU with `imu()`.

The targets are no part of the physics: they are kinematic (mocap) bodies that
fan_sim.truth places where their trajectories say whenever the world is looked at.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from fan_core.control.mount import GimbalState
from fan_core.control.servo import CameraMount
from fan_core.geometry import quat_to_matrix, yaw_to_quat
from fan_core.types import FloatArray, Pose
from fan_sim.realism.wind import Wind, WindLoad
from fan_sim.scenario import Scenario
from fan_sim.scene import MJ_TO_CV, build_model, camera_mount
from fan_sim.vehicle.params import CAMERA_NAME, MOTOR_NAMES, VEHICLE_BODY
from fan_sim.vehicle.sim_vehicle import SimVehicle, VehicleLimits


class WorldError(RuntimeError):
    """A request the world cannot serve; the message says why and what to do instead."""


@dataclass(frozen=True)
class ImuSample:
    """What an IMU on the vehicle reads, ideal (the bridge adds noise). Body FLU, world ENU.

    accel is the specific force over the last physics step (+9.81 on z at rest); the
    rest is the state at `time`.
    """

    time: float
    accel: FloatArray  # m/s^2, body FLU
    gyro: FloatArray  # rad/s, body FLU
    mag: FloatArray  # gauss, body FLU (field of the arena, scenes/arena.xml)
    quaternion: FloatArray  # (w, x, y, z) body -> world
    position: FloatArray  # m, world ENU
    velocity: FloatArray  # m/s, world ENU


class Physics:
    """MuJoCo's model and data of one scenario and everything that moves them.

    `steps` counts physics steps since `reset()`; whoever caches state derived from
    `data` (fan_sim.world) compares it to know whether the state moved.
    """

    def __init__(self, scenario: Scenario, external_motors: bool = False) -> None:
        self.scenario = scenario
        self.external_motors = external_motors
        self.model, self.tunnels = build_model(scenario)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._dt = float(m.opt.timestep)
        self._decimation = scenario.world.control_decimation
        self.vehicle_body_id = m.body(VEHICLE_BODY).id
        joint = int(m.body_jntadr[self.vehicle_body_id])
        self._qa, self._va = int(m.jnt_qposadr[joint]), int(m.jnt_dofadr[joint])
        self._cam_id = m.camera(CAMERA_NAME).id
        self._accel_adr = int(m.sensor_adr[m.sensor("imu_accel").id])
        self._motor_ids = [m.actuator(n).id for n in MOTOR_NAMES]
        self.steps = 0
        self._stepper: Callable[[], None] | None = None
        wind = scenario.world.wind
        self._wind_load = WindLoad(m, self.vehicle_body_id) if wind.active else None
        self._wind: Wind | None = None
        # The camera's mount: read before the gimbal moves the model's camera.
        self._mount = replace(camera_mount(m), gimbal=scenario.camera.mount.gimbal())
        self._gimbal = None if self._mount.gimbal is None else GimbalState(self._mount.gimbal)
        self._vehicle: SimVehicle | None = None
        if not external_motors:
            v = scenario.vehicle
            self._vehicle = SimVehicle(m, self.data, VehicleLimits(
                max_speed_mps=v.max_speed_mps, max_tilt_deg=v.max_tilt_deg,
                takeoff_speed_mps=v.takeoff_speed_mps, land_speed_mps=v.land_speed_mps,
                command_timeout_s=v.command_timeout_s))
        self.reset()

    def reset(self) -> None:
        """Back to t = 0: vehicle disarmed at its start, the wind's random draws those of
        any other run of this scenario and seed."""
        mujoco.mj_resetData(self.model, self.data)
        self.steps = 0
        if self._wind_load is not None:
            self._wind = Wind(self.scenario.world.wind, self.scenario.vehicle.altitude_m,
                              self._dt, self.scenario.scenario.seed)
        mujoco.mj_forward(self.model, self.data)
        if self._gimbal is not None:
            self._gimbal.reset()
        if self._vehicle is not None:
            self._vehicle.reset()

    # ------------------------------------------------------------------ time
    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def physics_dt(self) -> float:
        return self._dt

    @property
    def control_dt(self) -> float:
        return self._dt * self._decimation

    @property
    def vehicle(self) -> SimVehicle:
        if self._vehicle is None:
            raise WorldError("this World has external_motors=True: motor commands come from "
                             "set_motor_commands() and there is no in-process vehicle")
        return self._vehicle

    def step(self) -> None:
        """One physics step (the controller runs first when this step is a control tick)."""
        if self._vehicle is not None and self.steps % self._decimation == 0:
            self._vehicle.control_step(self.control_dt)
        self._advance(1)

    def set_stepper(self, stepper: Callable[[], None] | None) -> None:
        """Let `stepper` drive time: step_until calls it once per physics step instead of
        stepping itself, and it must advance the world by exactly one step (e.g. the PX4
        bridge: exchange messages, set_motor_commands, world.step()). None gives the
        stepping back."""
        self._stepper = stepper

    def step_until(self, t: float) -> None:
        """Step until the next step would pass simulated time `t` (s)."""
        goal = int(math.floor(t / self._dt + 1e-6))
        if self._stepper is not None:
            while self.steps < goal:
                before = self.steps
                self._stepper()
                if self.steps != before + 1:
                    raise WorldError(f"the stepper set with set_stepper() advanced the world "
                                     f"by {self.steps - before} steps, not 1; it must call "
                                     f"world.step() exactly once")
            return
        dec, veh = self._decimation, self._vehicle
        while self.steps < goal:
            if veh is None:
                self._advance(goal - self.steps)
                break
            phase = self.steps % dec
            if phase == 0:
                veh.control_step(self.control_dt)
            self._advance(min(dec - phase, goal - self.steps))

    def _advance(self, n: int) -> None:
        """`n` physics steps; with wind, its force and torque are set before each, and a
        gimbal's joints follow the body after each."""
        m, d = self.model, self.data
        wind, load, gimbal = self._wind, self._wind_load, self._gimbal
        if wind is None and gimbal is None:
            mujoco.mj_step(m, d, n)
            self.steps += n
            return
        frc = d.xfrc_applied[self.vehicle_body_id]
        qa = self._qa
        for _ in range(n):
            if wind is not None and load is not None:
                frc[:] = load.wrench6(d, wind.step())
            mujoco.mj_step(m, d)
            if gimbal is not None:
                gimbal.step(d.qpos[qa + 3:qa + 7], self._dt)
        self.steps += n

    # ------------------------------------------------------------------ vehicle
    def vehicle_pose(self) -> Pose:
        qa = self._qa
        return Pose(self.data.qpos[qa:qa + 3].copy(), self.data.qpos[qa + 3:qa + 7].copy())

    def vehicle_velocity(self) -> FloatArray:
        return self.data.qvel[self._va:self._va + 3].copy()

    def place_vehicle(self, position: tuple[float, float, float] | FloatArray,
                      yaw: float = 0.0, quaternion: FloatArray | None = None) -> None:
        """Teleport the vehicle (at rest, level, heading `yaw` rad ENU, or the given
        (w, x, y, z) orientation); the in-process vehicle then holds there (mode HOLD)
        when it is above the ground. For tests and for runs that start airborne."""
        qa, va = self._qa, self._va
        self.data.qpos[qa:qa + 3] = position
        if quaternion is None:
            quaternion = yaw_to_quat(yaw)
        q = np.asarray(quaternion, dtype=float)
        self.data.qpos[qa + 3:qa + 7] = q / np.linalg.norm(q)
        self.data.qvel[va:va + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)
        if self._gimbal is not None:
            self._gimbal.reset(self.data.qpos[qa + 3:qa + 7])
        if self._vehicle is not None:
            self._vehicle.reset()
            rest_z = float(self.model.body_pos[self.vehicle_body_id][2])
            if float(position[2]) > rest_z + 0.05:
                self._vehicle.start_airborne()

    # ------------------------------------------------------------------ wind, gimbal
    def wind_velocity(self) -> FloatArray:
        """The air's velocity (m/s, world ENU) during the last physics step."""
        return np.zeros(3) if self._wind is None else self._wind.velocity.copy()

    def wind_wrench(self) -> FloatArray:
        """The wind's (force, torque) on the vehicle during the last physics step, world
        frame, (6,): zeros in still air."""
        return self.data.xfrc_applied[self.vehicle_body_id].copy()

    @property
    def mount(self) -> CameraMount:
        """The camera's mount (rigid, or on the gimbal) as fan_core describes it."""
        return self._mount

    def gimbal_angles(self) -> tuple[float, float] | None:
        """The gimbal's joint angles (roll, pitch; rad) now, None on a rigid mount: what
        a gimbal reports on hardware."""
        return None if self._gimbal is None else self._gimbal.angles

    def aim_camera(self) -> None:
        """Turn MuJoCo's camera (in its body) to the gimbal's joint angles, so that renders,
        the segmentation and the camera pose all see it; nothing on a rigid mount. Takes
        effect at the next kinematics pass (mj_kinematics)."""
        if self._gimbal is None:
            return
        qa = self._qa
        quat = self.data.qpos[qa + 3:qa + 7]
        rot = self._mount.rotation_in_body(quat, self._gimbal.angles) @ MJ_TO_CV
        cam_quat = np.empty(4)
        mujoco.mju_mat2Quat(cam_quat, rot.reshape(-1))
        self.model.cam_quat[self._cam_id] = cam_quat

    def update_kinematics(self) -> None:
        """Positions and orientations of every body, camera and light from the state as it
        is (mocap bodies included), without stepping."""
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    # ------------------------------------------------------------------ external motors
    def set_motor_commands(self, commands: FloatArray | tuple[float, ...] | list[float]) -> None:
        """Motor commands 1..4 (PX4's none_iris numbering, docs/px4.md) in [0, 1]; values
        are clipped."""
        if self._vehicle is not None:
            raise WorldError("the in-process vehicle drives the motors; build the World with "
                             "external_motors=True to set motor commands from outside")
        u = np.asarray(commands, dtype=float).reshape(-1)
        if u.shape != (4,) or not np.all(np.isfinite(u)):
            raise WorldError(f"set_motor_commands needs 4 finite values, got {u.tolist()}")
        self.data.ctrl[self._motor_ids] = np.clip(u, 0.0, 1.0)

    def motor_commands(self) -> FloatArray:
        return self.data.ctrl[self._motor_ids].copy()

    def imu(self) -> ImuSample:
        d, qa, va = self.data, self._qa, self._va
        quat = d.qpos[qa + 3:qa + 7].copy()
        return ImuSample(
            time=float(d.time),
            accel=d.sensordata[self._accel_adr:self._accel_adr + 3].copy(),
            gyro=d.qvel[va + 3:va + 6].copy(),
            mag=quat_to_matrix(quat).T @ self.model.opt.magnetic,
            quaternion=quat,
            position=d.qpos[qa:qa + 3].copy(),
            velocity=d.qvel[va:va + 3].copy(),
        )
