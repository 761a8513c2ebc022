"""The simulated world of a scenario: physics, the in-process vehicle, kinematic targets,
the downward camera, and the ground truth that metrics need.

    world = World(load_scenario("rc_car"))
    world.vehicle.takeoff(world.scenario.vehicle.altitude_m)
    while world.time < 10.0:
        sim_frame = world.advance_frame()   # steps physics to the next camera tick, renders
        ...                                 # sim_frame.frame is what fan_core sees

Ground truth: every object (targets, tunnels, distractors) has its own id in the
segmentation render, and each target's `visible_fraction` says how much of it other
objects hide (see `World.render`).

Time is simulated: `step()` advances one physics step (1 / physics_rate_hz); the
vehicle's controller runs every `control_decimation` steps. Targets are evaluated
from their trajectories whenever the world is looked at (render, ground truth), so
they cost nothing between frames and never touch the physics.

With `external_motors=True` (the PX4 bridge) there is no built-in controller: the
caller sets the four motor commands with `set_motor_commands` and reads the IMU with
`imu()`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import mujoco
import numpy as np
import numpy.typing as npt

from fan_core.control.mount import GimbalState
from fan_core.control.servo import CameraMount
from fan_core.geometry import matrix_to_quat, quat_to_matrix, yaw_to_quat
from fan_core.types import BoolArray, CameraIntrinsics, FloatArray, Frame, Pose
from fan_sim.realism.ground import CloudCover
from fan_sim.realism.wind import Wind, WindLoad
from fan_sim.render import CameraRenderer, Int32Image
from fan_sim.scenario import Scenario
from fan_sim.scene import build_model, camera_mount, local_box_corners, target_body_name
from fan_sim.targets.motion import Trajectory, make_trajectory
from fan_sim.vehicle.params import CAMERA_NAME, MOTOR_NAMES, VEHICLE_BODY
from fan_sim.vehicle.sim_vehicle import SimVehicle, VehicleLimits

# OpenCV camera axes (x right, y down, z forward) from MuJoCo's (x right, y up, -z forward).
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])

# A target is occluded when less than this share of it can be seen (other objects hide
# the rest); the metrics' occlusion intervals and "visible again" use the same line.
OCCLUDED_BELOW = 0.5
# Below this many pixels of a target in the image (as if nothing hid it), its visible
# fraction comes from rays to points on it instead of from pixel counts.
MIN_FRACTION_PIXELS = 20
# Geom groups the camera renders (the renderer hides group 3: the vehicle's own frame).
VISIBLE_GROUPS = np.array([1, 1, 1, 0, 1, 1], dtype=np.uint8)
# Ray targets per axis on the top face of a target's box (3 x 3 = 9 rays), shrunk
# towards its centre so that they fall on the body rather than on the box's corners.
_RAY_GRID = np.array([-0.35, 0.0, 0.35])


class WorldError(RuntimeError):
    """A request the world cannot serve; the message says why and what to do instead."""


@dataclass(frozen=True)
class TargetTruth:
    """Ground truth of one target at a frame's time."""

    name: str
    kind: str
    label: int  # its id in SimFrame.segmentation (target index + 1)
    pose: Pose
    center_px: tuple[float, float] | None  # projection of its centre, None if outside
    in_view: bool  # the centre projects inside the image
    in_tunnel: bool  # its centre is inside a tunnel: hidden from above
    pixel_count: int | None  # visible pixels (None when segmentation was not rendered)
    # Share of the target that no other object hides from the camera, in [0, 1]: visible
    # pixels over the pixels it would cover with nothing in front of it, or, when less
    # than MIN_FRACTION_PIXELS of it would be in the image (or without segmentation),
    # the share of 9 rays from the camera to points on it that nothing blocks. So it is
    # known when the target is outside the image too (nothing hides it: 1.0).
    visible_fraction: float = 1.0
    # Pixels it would cover in this image with nothing in front of it; None when not
    # measured (no segmentation, or wholly in the image and none of it seen).
    unoccluded_pixel_count: int | None = None
    hidden_by: str | None = None  # the object hiding most of what is hidden of it

    @property
    def occluded(self) -> bool:
        """Hidden by other objects (any: a tunnel, a box, another target), whether or not
        it is in the image."""
        return self.visible_fraction < OCCLUDED_BELOW


@dataclass(frozen=True)
class SimFrame:
    frame: Frame
    # (H, W) object ids: 0 = ground (and the vehicle), k + 1 = target k, then the
    # tunnels and the distractors in scenario order; `object_names[id - 1]` names them.
    segmentation: Int32Image | None
    truth: tuple[TargetTruth, ...]
    object_names: tuple[str, ...] = ()

    def object_name(self, label: int) -> str:
        """The name of the object with segmentation id `label` ("ground" for 0)."""
        return self.object_names[label - 1] if label > 0 else "ground"

    def truth_of(self, name: str) -> TargetTruth:
        for t in self.truth:
            if t.name == name:
                return t
        raise KeyError(f"no target {name!r}; targets are {[t.name for t in self.truth]}")

    def mask(self, name: str) -> BoolArray:
        """Ground-truth (H, W) mask of one target; needs segmentation."""
        if self.segmentation is None:
            raise WorldError("this frame was rendered without segmentation; render with "
                             "segmentation=True to get ground-truth masks")
        return self.segmentation == self.truth_of(name).label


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


@dataclass(frozen=True)
class _Object:
    body_id: int
    center: FloatArray  # (3,) body frame
    corners: FloatArray  # (8, 3) body frame


class World:
    """One scenario's simulation. `external_motors`: no in-process vehicle, motors come
    from `set_motor_commands` (PX4 bridge). `segmentation`: render ground-truth labels
    by default (each render may override it)."""

    def __init__(self, scenario: Scenario, external_motors: bool = False,
                 segmentation: bool = True) -> None:
        self.scenario = scenario
        self.external_motors = external_motors
        self.segmentation = segmentation
        self.model, self.tunnels = build_model(scenario)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._dt = float(m.opt.timestep)
        self._decimation = scenario.world.control_decimation
        self._vehicle_id = m.body(VEHICLE_BODY).id
        joint = int(m.body_jntadr[self._vehicle_id])
        self._qa, self._va = int(m.jnt_qposadr[joint]), int(m.jnt_dofadr[joint])
        self._cam_id = m.camera(CAMERA_NAME).id
        self._accel_adr = int(m.sensor_adr[m.sensor("imu_accel").id])
        self._motor_ids = [m.actuator(n).id for n in MOTOR_NAMES]
        cam = scenario.camera
        self.intrinsics = CameraIntrinsics.from_fovy(float(m.cam_fovy[self._cam_id]),
                                                     cam.width, cam.height)
        self._frame_period = 1.0 / cam.rate_hz
        self._targets = list(scenario.targets)
        self._target_bodies = [m.body(target_body_name(t.name, t.kind)).id for t in self._targets]
        self._mocap = [int(m.body_mocapid[b]) for b in self._target_bodies]
        self._objects = self._index_objects()
        # Segmentation ids: dict order of _objects (targets, tunnels, distractors) + 1.
        self.object_names: tuple[str, ...] = tuple(self._objects)
        self._geom_labels = self._make_geom_labels()
        self._object_body_ids = np.array([o.body_id for o in self._objects.values()])
        self._object_corners = np.stack([o.corners for o in self._objects.values()])
        self._renderer: CameraRenderer | None = None
        self._stepper: Callable[[], None] | None = None
        self._vehicle: SimVehicle | None = None
        wind = scenario.world.wind
        self._wind_load = WindLoad(m, self._vehicle_id) if wind.active else None
        self._wind: Wind | None = None
        # The camera's mount: read before the gimbal moves the model's camera.
        self._mount = replace(camera_mount(m), gimbal=scenario.camera.mount.gimbal())
        self._gimbal = None if self._mount.gimbal is None else GimbalState(self._mount.gimbal)
        light = scenario.world.light
        self._sun = m.light("sun").id
        self._sun_diffuse = m.light_diffuse[self._sun].copy()
        self._clouds = None if light is None or light.cloud_depth <= 0.0 else CloudCover(
            light.cloud_depth, light.cloud_period_s, scenario.scenario.seed)
        if not external_motors:
            v = scenario.vehicle
            self._vehicle = SimVehicle(m, self.data, VehicleLimits(
                max_speed_mps=v.max_speed_mps, max_tilt_deg=v.max_tilt_deg,
                takeoff_speed_mps=v.takeoff_speed_mps, land_speed_mps=v.land_speed_mps,
                command_timeout_s=v.command_timeout_s))
        self.reset()

    # ------------------------------------------------------------------ setup
    def _index_objects(self) -> dict[str, _Object]:
        m = self.model
        bodies = {t.name: b for t, b in zip(self._targets, self._target_bodies, strict=True)}
        for t in self.scenario.tunnels:
            bodies[t.name] = m.body(t.name).id
        for d in self.scenario.distractors:
            name = d.name if d.shape in ("box", "cylinder", "sphere") else \
                target_body_name(d.name, d.shape)
            bodies[d.name] = m.body(name).id
        for o in self.scenario.occluders:
            bodies[o.name] = m.body(o.name).id
        out = {}
        for name, b in bodies.items():
            corners = local_box_corners(m, b)
            out[name] = _Object(b, corners.mean(axis=0), corners)
        return out

    def _make_geom_labels(self) -> npt.NDArray[np.int32]:
        """Segmentation id per geom: its object's (the body it hangs from under the world)."""
        m = self.model
        root_label = np.zeros(m.nbody, dtype=np.int32)
        for label, obj in enumerate(self._objects.values(), start=1):
            root_label[obj.body_id] = label
        return root_label[m.body_rootid[m.geom_bodyid]].astype(np.int32)

    def reset(self) -> None:
        """Back to t = 0: vehicle disarmed at its start, targets at their start, the same
        random draws as any other run of this scenario and seed."""
        mujoco.mj_resetData(self.model, self.data)
        self._steps = 0
        self._frame_index = 0
        self._tick = 0
        self._synced_step = -1
        seed = self.scenario.scenario.seed
        self._trajectories: list[Trajectory] = [
            make_trajectory(t, seed, k) for k, t in enumerate(self._targets)]
        if self._wind_load is not None:
            self._wind = Wind(self.scenario.world.wind, self.scenario.vehicle.altitude_m,
                              self._dt, seed)
        mujoco.mj_forward(self.model, self.data)
        if self._gimbal is not None:
            self._gimbal.reset()
        if self._vehicle is not None:
            self._vehicle.reset()
        self._sync()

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
    def frame_period(self) -> float:
        return self._frame_period

    @property
    def vehicle(self) -> SimVehicle:
        if self._vehicle is None:
            raise WorldError("this World has external_motors=True: motor commands come from "
                             "set_motor_commands() and there is no in-process vehicle")
        return self._vehicle

    def step(self) -> None:
        """One physics step (the controller runs first when this step is a control tick)."""
        if self._vehicle is not None and self._steps % self._decimation == 0:
            self._vehicle.control_step(self.control_dt)
        self._physics(1)

    def set_stepper(self, stepper: Callable[[], None] | None) -> None:
        """Let `stepper` drive time: step_until / advance_frame call it once per physics
        step instead of stepping themselves, and it must advance the world by exactly one
        step (e.g. the PX4 bridge: exchange messages, set_motor_commands, world.step()).
        None gives the stepping back to the world."""
        self._stepper = stepper

    def step_until(self, t: float) -> None:
        """Step until the next step would pass simulated time `t` (s)."""
        goal = int(math.floor(t / self._dt + 1e-6))
        if self._stepper is not None:
            while self._steps < goal:
                before = self._steps
                self._stepper()
                if self._steps != before + 1:
                    raise WorldError(f"the stepper set with set_stepper() advanced the world "
                                     f"by {self._steps - before} steps, not 1; it must call "
                                     f"world.step() exactly once")
            return
        dec, veh = self._decimation, self._vehicle
        while self._steps < goal:
            if veh is None:
                self._physics(goal - self._steps)
                break
            phase = self._steps % dec
            if phase == 0:
                veh.control_step(self.control_dt)
            self._physics(min(dec - phase, goal - self._steps))

    def _physics(self, n: int) -> None:
        """`n` physics steps; with wind, its force and torque are set before each."""
        m, d = self.model, self.data
        wind, load, gimbal = self._wind, self._wind_load, self._gimbal
        if wind is None and gimbal is None:
            mujoco.mj_step(m, d, n)
            self._steps += n
            return
        frc = d.xfrc_applied[self._vehicle_id]
        qa = self._qa
        for _ in range(n):
            if wind is not None and load is not None:
                frc[:] = load.wrench6(d, wind.step())
            mujoco.mj_step(m, d)
            if gimbal is not None:
                gimbal.step(d.qpos[qa + 3:qa + 7], self._dt)
        self._steps += n

    @property
    def mount(self) -> CameraMount:
        """The camera's mount (rigid, or on the gimbal) as fan_core describes it."""
        return self._mount

    def gimbal_angles(self) -> tuple[float, float] | None:
        """The gimbal's joint angles (roll, pitch; rad) now, None on a rigid mount: what
        a gimbal reports on hardware."""
        return None if self._gimbal is None else self._gimbal.angles

    def wind_velocity(self) -> FloatArray:
        """The air's velocity (m/s, world ENU) during the last physics step."""
        return np.zeros(3) if self._wind is None else self._wind.velocity.copy()

    def wind_wrench(self) -> FloatArray:
        """The wind's (force, torque) on the vehicle during the last physics step, world
        frame, (6,): zeros in still air."""
        return self.data.xfrc_applied[self._vehicle_id].copy()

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
        self._synced_step = -1
        if self._vehicle is not None:
            self._vehicle.reset()
            rest_z = float(self.model.body_pos[self._vehicle_id][2])
            if float(position[2]) > rest_z + 0.05:
                self._vehicle.start_airborne()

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

    # ------------------------------------------------------------------ ground truth
    @property
    def target_names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self._targets)

    def vehicle_pose(self) -> Pose:
        qa = self._qa
        return Pose(self.data.qpos[qa:qa + 3].copy(), self.data.qpos[qa + 3:qa + 7].copy())

    def vehicle_velocity(self) -> FloatArray:
        return self.data.qvel[self._va:self._va + 3].copy()

    def _target_index(self, name: str) -> int:
        for k, t in enumerate(self._targets):
            if t.name == name:
                return k
        raise KeyError(f"no target {name!r}; targets are {list(self.target_names)}")

    def target_pose(self, name: str, t: float | None = None) -> Pose:
        """Pose of a target's body (its origin: on the ground for ground targets) at
        time t (default: now)."""
        x, y, z, yaw = self._trajectories[self._target_index(name)].pose(
            self.time if t is None else t)
        return Pose(np.array([x, y, z]), yaw_to_quat(yaw))

    def target_velocity(self, name: str, t: float | None = None) -> FloatArray:
        """World velocity of a target (central difference of its trajectory)."""
        t = self.time if t is None else t
        h = 1e-3
        traj = self._trajectories[self._target_index(name)]
        a, b = traj.pose(max(t - h, 0.0)), traj.pose(t + h)
        return (np.array(b[:3]) - np.array(a[:3])) / (t + h - max(t - h, 0.0))

    def target_center(self, name: str) -> FloatArray:
        """World position of the centre of a target's (or any object's) geometry now."""
        self._sync()
        obj = self._object(name)
        return self.data.xpos[obj.body_id] + self.data.xmat[obj.body_id].reshape(3, 3) @ obj.center

    def in_tunnel(self, name: str) -> bool:
        p = self.target_center(name)
        return any(tb.contains(float(p[0]), float(p[1]), float(p[2])) for tb in self.tunnels)

    def tunnel_name(self, name: str) -> str | None:
        """The tunnel hiding target `name` now, or None."""
        p = self.target_center(name)
        for tb in self.tunnels:
            if tb.contains(float(p[0]), float(p[1]), float(p[2])):
                return tb.name
        return None

    # ------------------------------------------------------------------ camera
    def camera_pose(self) -> Pose:
        """Pose of the camera (OpenCV axes) in the world now."""
        self._sync()
        rot = self.data.cam_xmat[self._cam_id].reshape(3, 3) @ _MJ_TO_CV
        return Pose(self.data.cam_xpos[self._cam_id].copy(), matrix_to_quat(rot))

    def _object(self, name: str) -> _Object:
        try:
            return self._objects[name]
        except KeyError:
            raise KeyError(f"no object {name!r}; objects are {sorted(self._objects)}") from None

    def _to_camera(self, points_world: FloatArray) -> FloatArray:
        rot = self.data.cam_xmat[self._cam_id].reshape(3, 3) @ _MJ_TO_CV
        return (points_world - self.data.cam_xpos[self._cam_id]) @ rot

    def project_point(self, point_world: FloatArray) -> tuple[float, float] | None:
        """Pixel (u, v) of a world point in the current camera image, None if outside."""
        self._sync()
        pc = self._to_camera(np.asarray(point_world, dtype=float).reshape(1, 3))
        if pc[0, 2] <= 1e-6:
            return None
        u, v = self.intrinsics.project(pc)[0]
        if not (0.0 <= u < self.intrinsics.width and 0.0 <= v < self.intrinsics.height):
            return None
        return float(u), float(v)

    def project(self, name: str) -> tuple[float, float] | None:
        """Pixel (u, v) of the centre of a named object (target, tunnel, distractor) in
        the current camera image, or None when it is outside the image. This is where a
        simulated user clicks for a query `on = name`."""
        return self.project_point(self.target_center(name))

    def project_box(self, name: str) -> tuple[float, float, float, float] | None:
        """xyxy pixel box around a named object's geometry, clipped to the image; None
        when no part of it projects into the image."""
        self._sync()
        obj = self._object(name)
        b = obj.body_id
        pts = self.data.xpos[b] + obj.corners @ self.data.xmat[b].reshape(3, 3).T
        pc = self._to_camera(pts)
        pc = pc[pc[:, 2] > 1e-6]
        if len(pc) < len(obj.corners):  # partly behind the camera: no sensible box
            return None
        uv = self.intrinsics.project(pc)
        w, h = self.intrinsics.width, self.intrinsics.height
        x0, y0 = max(float(uv[:, 0].min()), 0.0), max(float(uv[:, 1].min()), 0.0)
        x1, y1 = min(float(uv[:, 0].max()), float(w)), min(float(uv[:, 1].max()), float(h))
        if x0 >= x1 or y0 >= y1:
            return None
        return x0, y0, x1, y1

    def _sync(self) -> None:
        """Targets to the current time and kinematics (incl. camera) to the current state,
        once per physics step at most."""
        if self._synced_step == self._steps:
            return
        t = self.time
        d = self.data
        for traj, mocap in zip(self._trajectories, self._mocap, strict=True):
            x, y, z, yaw = traj.pose(t)
            d.mocap_pos[mocap] = (x, y, z)
            d.mocap_quat[mocap] = yaw_to_quat(yaw)
        if self._gimbal is not None:
            self._aim_camera(self._gimbal.angles)
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_camlight(self.model, d)
        self._synced_step = self._steps

    def _aim_camera(self, angles: tuple[float, float]) -> None:
        """Turn MuJoCo's camera (in its body) to the gimbal's joint angles: renders, the
        segmentation and camera_pose() all see it."""
        qa = self._qa
        quat = self.data.qpos[qa + 3:qa + 7]
        rot = self._mount.rotation_in_body(quat, angles) @ _MJ_TO_CV
        cam_quat = np.empty(4)
        mujoco.mju_mat2Quat(cam_quat, rot.reshape(-1))
        self.model.cam_quat[self._cam_id] = cam_quat

    def _ensure_renderer(self) -> CameraRenderer:
        if self._renderer is None:
            cam = self.scenario.camera
            self._renderer = CameraRenderer(self.model, CAMERA_NAME, cam.width, cam.height,
                                            geom_labels=self._geom_labels)
        return self._renderer

    def render(self, segmentation: bool | None = None) -> SimFrame:
        """The camera image now, with intrinsics, camera pose and ground truth.

        Each target's `visible_fraction` costs a second segmentation render only in the
        frames where another object's image box overlaps the target's (then the target
        is drawn alone to count the pixels it would cover); otherwise the segmentation's
        own count is the unoccluded count, and a target outside the image is tested with
        9 rays.
        """
        seg_on = self.segmentation if segmentation is None else segmentation
        renderer = self._ensure_renderer()
        self._sync()
        if self._clouds is not None:  # the sun through the passing clouds, now
            self.model.light_diffuse[self._sun] = \
                self._sun_diffuse * self._clouds.transmission(self.time)
        rgb, seg = renderer.render(self.data, seg_on)
        counts = None if seg is None else [
            int(np.count_nonzero(seg == k + 1)) for k in range(len(self._targets))]
        frame = Frame(image=rgb, timestamp=self.time, intrinsics=self.intrinsics,
                      camera_pose=self.camera_pose(), index=self._frame_index)
        boxes = self._object_boxes()
        truth = tuple(self._truth(k, counts, boxes, seg) for k in range(len(self._targets)))
        self._frame_index += 1
        return SimFrame(frame=frame, segmentation=seg, truth=truth,
                        object_names=self.object_names)

    def _truth(self, k: int, counts: list[int] | None, boxes: FloatArray,
               seg: Int32Image | None) -> TargetTruth:
        t = self._targets[k]
        d = self.data
        b = self._target_bodies[k]
        obj = self._objects[t.name]
        center = d.xpos[b] + d.xmat[b].reshape(3, 3) @ obj.center
        px = self.project_point(center)
        cx, cy, cz = (float(v) for v in center)
        pixels = None if counts is None else counts[k]
        fraction, unoccluded, hider = self._visibility(k, pixels, boxes, seg)
        return TargetTruth(
            name=t.name, kind=t.kind, label=k + 1,
            pose=Pose(d.xpos[b].copy(), d.xquat[b].copy()),
            center_px=px, in_view=px is not None,
            in_tunnel=any(tb.contains(cx, cy, cz) for tb in self.tunnels),
            pixel_count=pixels, visible_fraction=fraction, unoccluded_pixel_count=unoccluded,
            hidden_by=None if hider is None else self.object_names[hider - 1],
        )

    # ------------------------------------------------------------------ visibility
    def _object_boxes(self) -> FloatArray:
        """(n_objects, 6) image box of every object now: x0, y0, x1, y1 (unclipped
        pixels) and its nearest and farthest depth; an object reaching behind the camera
        gets a box over the whole image."""
        d = self.data
        rot = d.xmat[self._object_body_ids].reshape(-1, 3, 3)
        world = d.xpos[self._object_body_ids][:, None, :] + np.einsum(
            "nij,nkj->nki", rot, self._object_corners)
        pc = self._to_camera(world.reshape(-1, 3)).reshape(world.shape)
        z = pc[..., 2]
        k = self.intrinsics
        safe = np.maximum(z, 1e-6)
        u = k.fx * pc[..., 0] / safe + k.cx
        v = k.fy * pc[..., 1] / safe + k.cy
        out = np.stack([u.min(1), v.min(1), u.max(1), v.max(1), z.min(1), z.max(1)], axis=1)
        behind = z.min(1) <= 1e-6
        out[behind, :4] = (-np.inf, -np.inf, np.inf, np.inf)
        return out

    def _visibility(self, k: int, pixels: int | None, boxes: FloatArray,
                    seg: Int32Image | None) -> tuple[float, int | None, int | None]:
        """(visible fraction, unoccluded pixel count in the image, id of the object
        hiding most of the hidden part or None) of target k; see TargetTruth."""
        x0, y0, x1, y1, _, _ = boxes[k]
        w, h = self.intrinsics.width, self.intrinsics.height
        outside = x1 <= 0 or y1 <= 0 or x0 >= w or y0 >= h
        in_front = self._may_hide(k, boxes)
        if not len(in_front):  # nothing can be in front of it
            return 1.0, 0 if outside and pixels is not None else pixels, None
        if pixels is None or seg is None or outside:
            fraction, hider = self._ray_visibility(k)
            return fraction, None if pixels is None else 0, hider
        partly_outside = x0 < 0 or y0 < 0 or x1 > w or y1 > h
        if pixels == 0 and not partly_outside and (x1 - x0) * (y1 - y0) >= 4 * MIN_FRACTION_PIXELS:
            # Wholly inside the image, big enough to show, and not a pixel of it seen
            # (in a tunnel, say): hidden, without a second render to count what is hidden.
            hider = self._ray_visibility(k)[1]
            nearest = int(in_front[np.argmin(boxes[in_front, 4])]) + 1
            return 0.0, None, hider if hider is not None else nearest
        alone = self._ensure_renderer().render_alone(self.data, k + 1) == k + 1
        unoccluded = int(np.count_nonzero(alone))
        if partly_outside or unoccluded < MIN_FRACTION_PIXELS:
            # The pixels in the image would speak for that part of it alone (its end
            # still under a tunnel's roof, say), or are too few: ask the rays.
            fraction, hider = self._ray_visibility(k)
            return fraction, unoccluded, hider
        in_front = np.bincount(seg[alone], minlength=k + 2)
        in_front[k + 1] = 0
        hider = int(np.argmax(in_front)) if in_front.any() else 0
        return min(pixels / unoccluded, 1.0), unoccluded, hider or None

    @staticmethod
    def _may_hide(k: int, boxes: FloatArray) -> npt.NDArray[np.intp]:
        """Indices of the objects whose image box (unclipped: also outside the image)
        overlaps target k's and reaches nearer the camera than the far side of the
        target: those that may hide some of it."""
        x0, y0, x1, y1, _, far = boxes[k]
        b = boxes
        hit = ((b[:, 0] < x1) & (b[:, 2] > x0) & (b[:, 1] < y1) & (b[:, 3] > y0)
               & (b[:, 4] < far))
        hit[k] = False
        return np.flatnonzero(hit)

    def _ray_visibility(self, k: int) -> tuple[float, int | None]:
        """Share of 9 rays from the camera to points on the top of target k's box that
        no other geom blocks (a ray that misses the target's mesh but meets nothing on
        the way to the point counts as seen), and the id of the object blocking most."""
        d = self.data
        b = self._target_bodies[k]
        corners = self._objects[self._targets[k].name].corners
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        gx, gy = np.meshgrid(_RAY_GRID, _RAY_GRID)
        local = np.stack([mid[0] + 2 * gx.ravel() * half[0], mid[1] + 2 * gy.ravel() * half[1],
                          np.full(gx.size, hi[2])], axis=1)
        points = d.xpos[b] + local @ d.xmat[b].reshape(3, 3).T
        origin = d.cam_xpos[self._cam_id].copy()
        vec = points - origin
        dist_to = np.linalg.norm(vec, axis=1)
        geomid = np.empty(len(points), dtype=np.int32)
        dist = np.empty(len(points))
        mujoco.mj_multiRay(self.model, d, origin, (vec / dist_to[:, None]).ravel(),
                           VISIBLE_GROUPS, 1, -1, geomid, dist, None, len(points),
                           float(dist_to.max()) + 1.0)
        labels = self._geom_labels[np.maximum(geomid, 0)]
        blocked = (geomid >= 0) & (dist < dist_to - 1e-3) & (labels != k + 1)
        if not blocked.any():
            return 1.0, None
        hider = int(np.bincount(labels[blocked]).argmax())
        return float(1.0 - blocked.mean()), hider or None

    def next_frame_time(self) -> float:
        """Time of the next camera tick (k / rate_hz) not before now."""
        k = max(self._tick, math.ceil(self.time / self._frame_period - 1e-9))
        return k * self._frame_period

    def advance_frame(self, segmentation: bool | None = None) -> SimFrame:
        """Step to the next camera tick (frame k at k / rate_hz) and render it."""
        t = self.next_frame_time()
        self._tick = round(t / self._frame_period) + 1
        self.step_until(t)
        return self.render(segmentation)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
