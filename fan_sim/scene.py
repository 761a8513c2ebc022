"""Build the MuJoCo model of a scenario: scenes/arena.xml (ground, light, quadrotor) plus
the scenario's targets (scenes/targets/<kind>.xml, as mocap bodies), tunnels and
distractors, with the scenario's physics rate, camera and motor lag applied.

Naming in the compiled model: target `car` of kind rc_car is body "car/rc_car"
(its geoms and materials carry the "car/" prefix); tunnel `t` is body "t" with geoms
"t/wall_left", "t/wall_right", "t/roof"; a distractor `d` is body "d".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from fan_core.control.servo import CameraMount
from fan_core.geometry import quat_to_matrix, yaw_to_quat
from fan_sim.paths import scenes_dir
from fan_sim.realism.ground import ground_texture
from fan_sim.scenario import (
    BoxOccluder,
    BridgeOccluder,
    DistractorSpec,
    Occluder,
    Scenario,
    TreeOccluder,
    TubeOccluder,
    TunnelSpec,
)
from fan_sim.vehicle.params import CAMERA_NAME, MOTOR_NAMES, VEHICLE_BODY

ARENA_FILE = "arena.xml"
KIND_BODY = {"rc_car": "rc_car", "drone": "drone", "brick": "brick"}
# The material that a `color` in the scenario replaces, per model.
KIND_MAIN_MATERIAL = {"rc_car": "car_paint", "drone": "tdrone_frame", "brick": "brick_clay"}
MIN_OFFSCREEN = (640, 480)  # room for a 640x480 overview render besides the camera
# OpenCV camera axes (x right, y down, z forward) from MuJoCo's (x right, y up, -z forward).
MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class TunnelBox:
    """A tunnel's inner volume: centre (x, y) on the ground, axis yaw, half sizes."""

    name: str
    x: float
    y: float
    yaw: float
    half_length: float
    half_width: float
    height: float
    floor: float = 0.0  # a raised tunnel's (tube's) inner floor

    def contains(self, px: float, py: float, pz: float) -> bool:
        dx, dy = px - self.x, py - self.y
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        u, v = c * dx + s * dy, -s * dx + c * dy
        return (abs(u) <= self.half_length and abs(v) <= self.half_width
                and self.floor <= pz <= self.height)


def tunnel_box(t: TunnelSpec) -> TunnelBox:
    return TunnelBox(t.name, t.position[0], t.position[1], math.radians(t.yaw_deg),
                     t.length_m / 2, t.inner_width_m / 2, t.inner_height_m)


def _add_tunnel(spec: mujoco.MjSpec, t: TunnelSpec) -> TunnelBox:
    body = spec.worldbody.add_body(name=t.name, pos=[t.position[0], t.position[1], 0.0],
                                   quat=yaw_to_quat(math.radians(t.yaw_deg)).tolist())
    hl, hw, h, w = t.length_m / 2, t.inner_width_m / 2, t.inner_height_m, t.wall_m
    rgba = [*t.color, 1.0]
    box = mujoco.mjtGeom.mjGEOM_BOX
    for side, sign in (("left", 1.0), ("right", -1.0)):
        body.add_geom(name=f"{t.name}/wall_{side}", type=box, size=[hl, w / 2, h / 2],
                      pos=[0.0, sign * (hw + w / 2), h / 2], rgba=rgba)
    body.add_geom(name=f"{t.name}/roof", type=box, size=[hl, hw + w, w / 2],
                  pos=[0.0, 0.0, h + w / 2], rgba=rgba)
    return tunnel_box(t)


def _add_distractor(spec: mujoco.MjSpec, d: DistractorSpec) -> None:
    z0 = d.position[2] if len(d.position) == 3 else 0.0
    quat = yaw_to_quat(math.radians(d.yaw_deg)).tolist()
    if d.shape in KIND_BODY:
        _attach_model(spec, d.shape, d.name, [d.position[0], d.position[1], z0], quat,
                      mocap=False, color=d.color)
        return
    rgba = [*(d.color or (0.6, 0.6, 0.6)), 1.0]
    if d.shape == "box":
        size, zc = [s / 2 for s in d.size[:3]], d.size[2] / 2
        gtype = mujoco.mjtGeom.mjGEOM_BOX
    elif d.shape == "cylinder":
        size, zc = [d.size[0], d.size[1] / 2, 0.0], d.size[1] / 2
        gtype = mujoco.mjtGeom.mjGEOM_CYLINDER
    else:
        size, zc = [d.size[0], 0.0, 0.0], d.size[0]
        gtype = mujoco.mjtGeom.mjGEOM_SPHERE
    body = spec.worldbody.add_body(name=d.name, pos=[d.position[0], d.position[1], z0 + zc],
                                   quat=quat)
    body.add_geom(name=f"{d.name}/geom", type=gtype, size=size, rgba=rgba)


# Colours of the occluder types when the scenario gives none.
OCCLUDER_COLORS = {"tree": (0.20, 0.36, 0.16), "trunk": (0.36, 0.25, 0.16),
                   "bridge": (0.55, 0.53, 0.50), "box": (0.45, 0.40, 0.35),
                   "tube": (0.50, 0.50, 0.56)}


def _add_occluder(spec: mujoco.MjSpec, o: Occluder) -> TunnelBox | None:
    """Body `o.name` with the occluder's geoms ("<name>/<part>"); a tube's inner volume
    (it hides the flying targets inside it) is returned as a TunnelBox."""
    body = spec.worldbody.add_body(name=o.name, pos=[o.position[0], o.position[1], 0.0],
                                   quat=yaw_to_quat(math.radians(o.yaw_deg)).tolist())
    rgba = [*(o.color or OCCLUDER_COLORS[o.type]), 1.0]
    box = mujoco.mjtGeom.mjGEOM_BOX
    if isinstance(o, TreeOccluder):
        r, depth = o.canopy_radius_m, o.canopy_depth_m
        trunk_top = o.height_m - depth / 2
        body.add_geom(name=f"{o.name}/trunk", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                      size=[o.trunk_radius_m, trunk_top / 2, 0.0], pos=[0.0, 0.0, trunk_top / 2],
                      rgba=[*OCCLUDER_COLORS["trunk"], 1.0])
        body.add_geom(name=f"{o.name}/canopy", type=mujoco.mjtGeom.mjGEOM_ELLIPSOID,
                      size=[r, r, depth / 2], pos=[0.0, 0.0, o.height_m - depth / 2], rgba=rgba)
    elif isinstance(o, BridgeOccluder):
        hl, hw = o.length_m / 2, o.width_m / 2
        body.add_geom(name=f"{o.name}/deck", type=box, size=[hl, hw, o.deck_m / 2],
                      pos=[0.0, 0.0, o.clearance_m + o.deck_m / 2], rgba=rgba)
        for end, sign in (("a", 1.0), ("b", -1.0)):
            body.add_geom(name=f"{o.name}/pier_{end}", type=box,
                          size=[o.pier_m / 2, hw, o.clearance_m / 2],
                          pos=[sign * (hl - o.pier_m / 2), 0.0, o.clearance_m / 2], rgba=rgba)
    elif isinstance(o, BoxOccluder):
        sx, sy, sz = o.size
        body.add_geom(name=f"{o.name}/box", type=box, size=[sx / 2, sy / 2, sz / 2],
                      pos=[0.0, 0.0, o.elevation_m + sz / 2], rgba=rgba)
    elif isinstance(o, TubeOccluder):
        hl, hw, h, w, z0 = (o.length_m / 2, o.inner_width_m / 2, o.inner_height_m, o.wall_m,
                            o.elevation_m)
        for side, sign in (("left", 1.0), ("right", -1.0)):
            body.add_geom(name=f"{o.name}/wall_{side}", type=box, size=[hl, w / 2, h / 2],
                          pos=[0.0, sign * (hw + w / 2), z0 + h / 2], rgba=rgba)
        body.add_geom(name=f"{o.name}/roof", type=box, size=[hl, hw + w, w / 2],
                      pos=[0.0, 0.0, z0 + h + w / 2], rgba=rgba)
        body.add_geom(name=f"{o.name}/floor", type=box, size=[hl, hw + w, w / 2],
                      pos=[0.0, 0.0, z0 - w / 2], rgba=rgba)
        return TunnelBox(o.name, o.position[0], o.position[1], math.radians(o.yaw_deg),
                         hl, hw, z0 + h, floor=z0)
    return None


def _make_ground(spec: mujoco.MjSpec, scenario: Scenario) -> None:
    """The ground's texture made by code (fan_sim.realism.ground), one tile per tile_m."""
    g, size = scenario.world.ground, scenario.world.ground_size_m
    image = ground_texture(g, scenario.scenario.seed)
    tex = spec.texture("ground_tex")
    tex.builtin = mujoco.mjtBuiltin.mjBUILTIN_NONE
    tex.width, tex.height, tex.nchannel = image.shape[1], image.shape[0], 3
    tex.data = image.tobytes()
    spec.material("ground").texrepeat = [size / g.tile_m, size / g.tile_m]


def _attach_model(spec: mujoco.MjSpec, kind: str, name: str, pos: list[float],
                  quat: list[float], mocap: bool, color: tuple[float, ...] | None) -> str:
    path = scenes_dir() / "targets" / f"{kind}.xml"
    if not path.is_file():
        raise FileNotFoundError(f"model of kind {kind!r} not found at {path}; is "
                                f"FAN_SCENES_DIR pointing at the scenes folder?")
    child = mujoco.MjSpec.from_file(str(path))
    frame = spec.worldbody.add_frame(pos=pos, quat=quat)
    body = frame.attach_body(child.body(KIND_BODY[kind]), f"{name}/", "")
    body.mocap = mocap
    if color is not None:
        spec.material(f"{name}/{KIND_MAIN_MATERIAL[kind]}").rgba = [*color, 1.0]
    return str(body.name)


def target_body_name(name: str, kind: str) -> str:
    return f"{name}/{KIND_BODY[kind]}"


def build_spec(scenario: Scenario) -> tuple[mujoco.MjSpec, list[TunnelBox]]:
    arena = scenes_dir() / ARENA_FILE
    if not arena.is_file():
        raise FileNotFoundError(f"scene {arena} not found; set FAN_SCENES_DIR to the folder "
                                f"holding {ARENA_FILE} (the repository's scenes/)")
    spec = mujoco.MjSpec.from_file(str(arena))
    w, cam, veh = scenario.world, scenario.camera, scenario.vehicle
    spec.option.timestep = w.physics_dt
    half = w.ground_size_m / 2
    ground = spec.geom("ground")
    ground.size = [half, half, ground.size[2]]
    spec.material("ground").texrepeat = [w.ground_size_m, w.ground_size_m]  # 1 m tiles
    if w.ground.type != "checker":
        _make_ground(spec, scenario)
    if w.light is not None:
        sun, light = spec.light("sun"), w.light
        sun.dir = list(light.direction())
        sun.diffuse = [light.intensity * c for c in light.color]
        # The sky's light instead of the headlight (a light at the camera, no shadows).
        spec.visual.headlight.ambient = [light.ambient] * 3
        spec.visual.headlight.diffuse = [0.0, 0.0, 0.0]
    if w.shadows:
        spec.visual.quality.shadowsize = 2048
        spec.light("sun").castshadow = True
    spec.visual.global_.offwidth = max(cam.width, MIN_OFFSCREEN[0])
    spec.visual.global_.offheight = max(cam.height, MIN_OFFSCREEN[1])
    spec.camera(CAMERA_NAME).fovy = cam.fovy_deg
    for motor in MOTOR_NAMES:
        act = spec.actuator(motor)
        if veh.motor_time_constant_s > 0:
            act.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
            act.dynprm[0] = veh.motor_time_constant_s
        else:
            act.dyntype = mujoco.mjtDyn.mjDYN_NONE
    vehicle = spec.body("vehicle")
    vehicle.pos = [veh.start[0], veh.start[1], vehicle.pos[2]]
    vehicle.quat = yaw_to_quat(math.radians(veh.yaw_deg)).tolist()
    for t in scenario.targets:
        _attach_model(spec, t.kind, t.name, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0],
                      mocap=True, color=t.color)
    tunnels = [_add_tunnel(spec, t) for t in scenario.tunnels]
    for d in scenario.distractors:
        _add_distractor(spec, d)
    for o in scenario.occluders:
        tube = _add_occluder(spec, o)
        if tube is not None:
            tunnels.append(tube)
    return spec, tunnels


def build_model(scenario: Scenario) -> tuple[mujoco.MjModel, list[TunnelBox]]:
    spec, tunnels = build_spec(scenario)
    return spec.compile(), tunnels


def body_geoms(model: mujoco.MjModel, body_id: int) -> np.ndarray:
    """Ids of the geoms attached to one body."""
    start, n = int(model.body_geomadr[body_id]), int(model.body_geomnum[body_id])
    return np.arange(start, start + n) if start >= 0 else np.zeros(0, dtype=int)


def local_box_corners(model: mujoco.MjModel, body_id: int) -> np.ndarray:
    """(8, 3) corners of the box around a body's geoms, in the body frame."""
    pts = []
    for g in body_geoms(model, body_id):
        center, half = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        mat = quat_to_matrix(model.geom_quat[g])
        for sx in (-1, 1):
            for sy in (-1, 1):
                for sz in (-1, 1):
                    pts.append(model.geom_pos[g] + mat @ (center + half * np.array([sx, sy, sz])))
    p = np.array(pts)
    lo, hi = p.min(axis=0), p.max(axis=0)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                     for z in (lo[2], hi[2])])


def camera_mount(model: mujoco.MjModel) -> CameraMount:
    """The vehicle camera's mount as the model defines it (scenes/quadrotor.xml): its
    position in the vehicle body and its orientation with OpenCV axes, which is what
    fan_core needs to turn the vehicle's pose into the camera's."""
    cam, body = model.camera(CAMERA_NAME), model.body(VEHICLE_BODY)
    if int(cam.bodyid[0]) != body.id or int(model.cam_mode[cam.id]) != int(
            mujoco.mjtCamLight.mjCAMLIGHT_FIXED):
        raise ValueError(f"camera {CAMERA_NAME!r} must be fixed to body {VEHICLE_BODY!r} "
                         f"(mode fixed) for its mount to be known; check scenes/quadrotor.xml")
    rotation = quat_to_matrix(model.cam_quat[cam.id]) @ MJ_TO_CV
    return CameraMount(rotation=rotation, offset=model.cam_pos[cam.id].copy())
