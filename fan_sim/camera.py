"""The vehicle's downward camera in the MuJoCo model: where it is, where world points fall
in its image, and what it renders (under the scenario's passing clouds).

Every method reads the model's kinematics as they are: the caller (fan_sim.world) brings
them to the current state first (targets placed, gimbal aimed, mj_kinematics). The
camera's axes are OpenCV's (x right, y down, z forward), as fan_core's.

Camera effects on the image the follower sees (blur, exposure, noise, JPEG) are
fan_sim.realism.camera's; this camera renders the ideal image.
"""

from __future__ import annotations

import mujoco
import numpy as np

from fan_core.geometry import matrix_to_quat
from fan_core.types import CameraIntrinsics, FloatArray, ImageU8, Pose
from fan_sim.realism.ground import CloudCover
from fan_sim.render import CameraRenderer, Int32Image
from fan_sim.scenario import Scenario
from fan_sim.scene import MJ_TO_CV
from fan_sim.vehicle.params import CAMERA_NAME

# Nearer than this (m, along the optical axis) a point counts as behind the camera.
MIN_DEPTH = 1e-6

Box = tuple[float, float, float, float]


class SimCamera:
    """The camera of one scenario's model. `geom_labels`: the segmentation id of every
    model geom (fan_sim.truth numbers the objects)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, scenario: Scenario,
                 geom_labels: Int32Image) -> None:
        self._model, self._data = model, data
        self._id = model.camera(CAMERA_NAME).id
        cam = scenario.camera
        self._size = cam.width, cam.height
        self.intrinsics = CameraIntrinsics.from_fovy(float(model.cam_fovy[self._id]),
                                                     cam.width, cam.height)
        self.frame_period = 1.0 / cam.rate_hz
        self._geom_labels = geom_labels
        self._renderer: CameraRenderer | None = None
        light = scenario.world.light
        self._sun = model.light("sun").id
        self._sun_diffuse = model.light_diffuse[self._sun].copy()
        self._clouds = None if light is None or light.cloud_depth <= 0.0 else CloudCover(
            light.cloud_depth, light.cloud_period_s, scenario.scenario.seed)

    # ------------------------------------------------------------------ geometry
    def pose(self) -> Pose:
        """Pose of the camera (OpenCV axes) in the world."""
        d = self._data
        rot = d.cam_xmat[self._id].reshape(3, 3) @ MJ_TO_CV
        return Pose(d.cam_xpos[self._id].copy(), matrix_to_quat(rot))

    def position(self) -> FloatArray:
        """The camera's optical centre in the world (m)."""
        return self._data.cam_xpos[self._id].copy()

    def to_camera(self, points_world: FloatArray) -> FloatArray:
        """(n, 3) world points in the camera frame (OpenCV axes)."""
        d = self._data
        rot = d.cam_xmat[self._id].reshape(3, 3) @ MJ_TO_CV
        return (points_world - d.cam_xpos[self._id]) @ rot

    def project_point(self, point_world: FloatArray) -> tuple[float, float] | None:
        """Pixel (u, v) of a world point in the image, None if outside it or behind."""
        pc = self.to_camera(np.asarray(point_world, dtype=float).reshape(1, 3))
        if pc[0, 2] <= MIN_DEPTH:
            return None
        u, v = self.intrinsics.project(pc)[0]
        if not (0.0 <= u < self.intrinsics.width and 0.0 <= v < self.intrinsics.height):
            return None
        return float(u), float(v)

    def project_box(self, points_world: FloatArray) -> Box | None:
        """xyxy pixel box around (n, 3) world points (an object's box corners), clipped
        to the image; None when a point is behind the camera or none reaches the image."""
        pc = self.to_camera(points_world)
        pc = pc[pc[:, 2] > MIN_DEPTH]
        if len(pc) < len(points_world):  # partly behind the camera: no sensible box
            return None
        uv = self.intrinsics.project(pc)
        w, h = self.intrinsics.width, self.intrinsics.height
        x0, y0 = max(float(uv[:, 0].min()), 0.0), max(float(uv[:, 1].min()), 0.0)
        x1, y1 = min(float(uv[:, 0].max()), float(w)), min(float(uv[:, 1].max()), float(h))
        if x0 >= x1 or y0 >= y1:
            return None
        return x0, y0, x1, y1

    def image_boxes(self, points_world: FloatArray) -> FloatArray:
        """(n, 6) image box of each of n point sets ((n, k, 3) world points): x0, y0, x1,
        y1 (unclipped pixels) and the nearest and farthest depth; a set reaching behind
        the camera gets a box over the whole image."""
        pc = self.to_camera(points_world.reshape(-1, 3)).reshape(points_world.shape)
        z = pc[..., 2]
        k = self.intrinsics
        safe = np.maximum(z, MIN_DEPTH)
        u = k.fx * pc[..., 0] / safe + k.cx
        v = k.fy * pc[..., 1] / safe + k.cy
        out = np.stack([u.min(1), v.min(1), u.max(1), v.max(1), z.min(1), z.max(1)], axis=1)
        behind = z.min(1) <= MIN_DEPTH
        out[behind, :4] = (-np.inf, -np.inf, np.inf, np.inf)
        return out

    # ------------------------------------------------------------------ images
    @property
    def renderer(self) -> CameraRenderer:
        """The off-screen renderer, made on first use (an OpenGL context)."""
        if self._renderer is None:
            w, h = self._size
            self._renderer = CameraRenderer(self._model, CAMERA_NAME, w, h,
                                            geom_labels=self._geom_labels)
        return self._renderer

    def render(self, segmentation: bool) -> tuple[ImageU8, Int32Image | None]:
        """The RGB image now under the sky now, and the segmentation when asked (ids as
        `geom_labels` gives them)."""
        renderer = self.renderer
        if self._clouds is not None:  # the sun through the passing clouds, now
            self._model.light_diffuse[self._sun] = \
                self._sun_diffuse * self._clouds.transmission(float(self._data.time))
        return renderer.render(self._data, segmentation)

    def render_alone(self, label: int) -> Int32Image:
        """The segmentation of the last rendered scene with only object `label` in it."""
        return self.renderer.render_alone(self._data, label)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
