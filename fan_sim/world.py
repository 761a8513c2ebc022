"""The simulated world of a scenario: the composition of its physics, its ground truth and
its camera, stepped to the camera's clock (dm_control's Environment over its Physics).

    world = World(load_scenario("rc_car"))
    world.vehicle.takeoff(world.scenario.vehicle.altitude_m)
    while world.time < 10.0:
        sim_frame = world.advance_frame()   # steps physics to the next camera tick, renders
        ...                                 # sim_frame.frame is what fan_core sees

Where things live:

- fan_sim.physics (`world.physics`): MuJoCo's model and data, stepping (`step`,
  `step_until`, `set_stepper`), the in-process vehicle, the wind, the gimbal, and the
  motor / IMU port PX4 drives (sitl.port.SimulatorPort, which the World satisfies);
- fan_sim.truth (`world.ground_truth`): the targets' trajectories, the scene's objects
  and segmentation ids, tunnels, and each target's visibility (`TargetTruth`, `SimFrame`);
- fan_sim.camera (`world.camera`): the camera's pose, projection of world points, and
  rendering.

The World keeps them consistent: before anything looks at the scene it places the
targets at the current time, aims the gimbal's camera and updates the kinematics, once
per physics step at most.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import mujoco

from fan_core.control.servo import CameraMount
from fan_core.types import CameraIntrinsics, FloatArray, Frame, Pose
from fan_sim.camera import SimCamera
from fan_sim.physics import ImuSample, Physics, WorldError
from fan_sim.scenario import Scenario
from fan_sim.scene import TunnelBox
from fan_sim.truth import (
    MIN_FRACTION_PIXELS,
    OCCLUDED_BELOW,
    VISIBLE_GROUPS,
    GroundTruth,
    SimFrame,
    TargetTruth,
)
from fan_sim.vehicle.sim_vehicle import SimVehicle

__all__ = ["MIN_FRACTION_PIXELS", "OCCLUDED_BELOW", "VISIBLE_GROUPS", "ImuSample",
           "SimFrame", "TargetTruth", "World", "WorldError"]


class World:
    """One scenario's simulation. `external_motors`: no in-process vehicle, motors come
    from `set_motor_commands` (PX4 bridge). `segmentation`: render ground-truth labels
    by default (each render may override it)."""

    def __init__(self, scenario: Scenario, external_motors: bool = False,
                 segmentation: bool = True) -> None:
        self.scenario = scenario
        self.external_motors = external_motors
        self.segmentation = segmentation
        self.physics = Physics(scenario, external_motors)
        self.ground_truth = GroundTruth(self.physics.model, self.physics.data, scenario,
                                        self.physics.tunnels)
        self.camera = SimCamera(self.physics.model, self.physics.data, scenario,
                                self.ground_truth.geom_labels)
        self._start()

    def _start(self) -> None:
        """The World's own state at t = 0 (its parts are at their start)."""
        self._frame_index = 0
        self._tick = 0
        self._synced_step = -1
        self._sync()

    def reset(self) -> None:
        """Back to t = 0: vehicle disarmed at its start, targets at their start, the same
        random draws as any other run of this scenario and seed."""
        self.physics.reset()
        self.ground_truth.reset()
        self._start()

    # ------------------------------------------------------------------ the parts' state
    @property
    def model(self) -> mujoco.MjModel:
        return self.physics.model

    @property
    def data(self) -> mujoco.MjData:
        return self.physics.data

    @property
    def tunnels(self) -> list[TunnelBox]:
        return self.physics.tunnels

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.camera.intrinsics

    @property
    def object_names(self) -> tuple[str, ...]:
        """Names of the segmentation ids 1, 2, ... (SimFrame.object_names)."""
        return self.ground_truth.object_names

    # ------------------------------------------------------------------ time
    @property
    def time(self) -> float:
        return self.physics.time

    @property
    def physics_dt(self) -> float:
        return self.physics.physics_dt

    @property
    def control_dt(self) -> float:
        return self.physics.control_dt

    @property
    def frame_period(self) -> float:
        return self.camera.frame_period

    @property
    def vehicle(self) -> SimVehicle:
        return self.physics.vehicle

    def step(self) -> None:
        """One physics step (the controller runs first when this step is a control tick)."""
        self.physics.step()

    def set_stepper(self, stepper: Callable[[], None] | None) -> None:
        """Let `stepper` drive time: step_until / advance_frame call it once per physics
        step instead of stepping themselves, and it must advance the world by exactly one
        step (e.g. the PX4 bridge: exchange messages, set_motor_commands, world.step()).
        None gives the stepping back to the world."""
        self.physics.set_stepper(stepper)

    def step_until(self, t: float) -> None:
        """Step until the next step would pass simulated time `t` (s)."""
        self.physics.step_until(t)

    def next_frame_time(self) -> float:
        """Time of the next camera tick (k / rate_hz) not before now."""
        period = self.camera.frame_period
        k = max(self._tick, math.ceil(self.time / period - 1e-9))
        return k * period

    def advance_frame(self, segmentation: bool | None = None) -> SimFrame:
        """Step to the next camera tick (frame k at k / rate_hz) and render it."""
        t = self.next_frame_time()
        self._tick = round(t / self.camera.frame_period) + 1
        self.step_until(t)
        return self.render(segmentation)

    # ------------------------------------------------------------------ vehicle, wind, gimbal
    @property
    def mount(self) -> CameraMount:
        """The camera's mount (rigid, or on the gimbal) as fan_core describes it."""
        return self.physics.mount

    def gimbal_angles(self) -> tuple[float, float] | None:
        """The gimbal's joint angles (roll, pitch; rad) now, None on a rigid mount."""
        return self.physics.gimbal_angles()

    def wind_velocity(self) -> FloatArray:
        """The air's velocity (m/s, world ENU) during the last physics step."""
        return self.physics.wind_velocity()

    def wind_wrench(self) -> FloatArray:
        """The wind's (force, torque) on the vehicle during the last physics step (6,)."""
        return self.physics.wind_wrench()

    def place_vehicle(self, position: tuple[float, float, float] | FloatArray,
                      yaw: float = 0.0, quaternion: FloatArray | None = None) -> None:
        """Teleport the vehicle (at rest, level, heading `yaw` rad ENU, or the given
        (w, x, y, z) orientation); the in-process vehicle then holds there (mode HOLD)
        when it is above the ground. For tests and for runs that start airborne."""
        self.physics.place_vehicle(position, yaw, quaternion)
        self._synced_step = -1

    def vehicle_pose(self) -> Pose:
        return self.physics.vehicle_pose()

    def vehicle_velocity(self) -> FloatArray:
        return self.physics.vehicle_velocity()

    # ------------------------------------------------------------------ external motors
    def set_motor_commands(self, commands: FloatArray | tuple[float, ...] | list[float]) -> None:
        """Motor commands 1..4 (PX4's none_iris numbering, docs/px4.md) in [0, 1]; values
        are clipped."""
        self.physics.set_motor_commands(commands)

    def motor_commands(self) -> FloatArray:
        return self.physics.motor_commands()

    def imu(self) -> ImuSample:
        return self.physics.imu()

    # ------------------------------------------------------------------ ground truth
    @property
    def target_names(self) -> tuple[str, ...]:
        return self.ground_truth.target_names

    def target_pose(self, name: str, t: float | None = None) -> Pose:
        """Pose of a target's body (its origin: on the ground for ground targets) at
        time t (default: now)."""
        return self.ground_truth.target_pose(name, self.time if t is None else t)

    def target_velocity(self, name: str, t: float | None = None) -> FloatArray:
        """World velocity of a target (central difference of its trajectory)."""
        return self.ground_truth.target_velocity(name, self.time if t is None else t)

    def target_center(self, name: str) -> FloatArray:
        """World position of the centre of a target's (or any object's) geometry now."""
        self._sync()
        return self.ground_truth.object_center(name)

    def in_tunnel(self, name: str) -> bool:
        return self.tunnel_name(name) is not None

    def tunnel_name(self, name: str) -> str | None:
        """The tunnel hiding target `name` now, or None."""
        return self.ground_truth.tunnel_at(self.target_center(name))

    # ------------------------------------------------------------------ camera
    def camera_pose(self) -> Pose:
        """Pose of the camera (OpenCV axes) in the world now."""
        self._sync()
        return self.camera.pose()

    def project_point(self, point_world: FloatArray) -> tuple[float, float] | None:
        """Pixel (u, v) of a world point in the current camera image, None if outside."""
        self._sync()
        return self.camera.project_point(point_world)

    def project(self, name: str) -> tuple[float, float] | None:
        """Pixel (u, v) of the centre of a named object (target, tunnel, distractor) in
        the current camera image, or None when it is outside the image. This is where a
        simulated user clicks for a query `on = name`."""
        return self.project_point(self.target_center(name))

    def project_box(self, name: str) -> tuple[float, float, float, float] | None:
        """xyxy pixel box around a named object's geometry, clipped to the image; None
        when no part of it projects into the image."""
        self._sync()
        return self.camera.project_box(self.ground_truth.object_corners(name))

    def render(self, segmentation: bool | None = None) -> SimFrame:
        """The camera image now, with intrinsics, camera pose and ground truth (see
        GroundTruth.frame_truth for what the visible fractions cost)."""
        seg_on = self.segmentation if segmentation is None else segmentation
        self._sync()
        rgb, seg = self.camera.render(seg_on)
        frame = Frame(image=rgb, timestamp=self.time, intrinsics=self.camera.intrinsics,
                      camera_pose=self.camera.pose(), index=self._frame_index)
        truth = self.ground_truth.frame_truth(self.camera, seg)
        self._frame_index += 1
        return SimFrame(frame=frame, segmentation=seg, truth=truth,
                        object_names=self.ground_truth.object_names)

    def _sync(self) -> None:
        """Targets to the current time and kinematics (incl. camera) to the current state,
        once per physics step at most."""
        if self._synced_step == self.physics.steps:
            return
        self.ground_truth.place_targets(self.time)
        self.physics.aim_camera()
        self.physics.update_kinematics()
        self._synced_step = self.physics.steps

    def close(self) -> None:
        self.camera.close()

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
