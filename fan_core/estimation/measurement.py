"""Between the image and the ground: a target pixel as a ground measurement with its
covariance, and a ground point (with its covariance) as a pixel (with its covariance).

Both go through the camera's full pose (the vehicle's state and the `CameraMount`), so
they are tilt-corrected, and both linearise with a central difference: one pixel, or
one centimetre, is small against the scale over which the projection bends.
"""

from __future__ import annotations

import numpy as np

from fan_core.control.servo import ground_offset
from fan_core.estimation.target_filter import GroundMeasurement
from fan_core.types import CameraIntrinsics, FloatArray, Pose

_DU_PX = 1.0  # pixel step of the measurement Jacobian
_DX_M = 0.01  # ground step of the projection Jacobian


def ground_point(pixel: tuple[float, float], intrinsics: CameraIntrinsics, pose: Pose,
                 plane_height: float = 0.0) -> FloatArray | None:
    """World xy where the ray through `pixel` meets z = plane_height (None: it does not)."""
    offset = ground_offset(pixel, intrinsics, pose, plane_height)
    return None if offset is None else offset + pose.position[:2]


def ground_points(pixels: FloatArray, intrinsics: CameraIntrinsics, pose: Pose,
                  plane_height: float = 0.0) -> FloatArray:
    """`ground_point` of each row of `pixels` (N x 2, u v) at once: N x 2 world xy, NaN
    where the ray does not meet the plane."""
    px = np.atleast_2d(np.asarray(pixels, dtype=float))
    rays = np.stack([(px[:, 0] - intrinsics.cx) / intrinsics.fx,
                     (px[:, 1] - intrinsics.cy) / intrinsics.fy, np.ones(len(px))], axis=1)
    world = rays @ pose.rotation().T
    depth = plane_height - float(pose.position[2])
    out = np.full((len(px), 2), np.nan)
    if depth >= 0.0:
        return out
    down = world[:, 2] < -1e-6
    out[down] = pose.position[:2] + world[down, :2] * (depth / world[down, 2:3])
    return out


def ground_measurement(pixel: tuple[float, float], timestamp: float,
                       intrinsics: CameraIntrinsics, pose: Pose, plane_height: float,
                       noise_px: float) -> GroundMeasurement | None:
    """The target's ground position from its pixel, with the covariance of an isotropic
    pixel noise of `noise_px` (std) mapped through the ray's Jacobian: far and oblique
    rays give wide, elongated covariances, as they should."""
    centre = ground_point(pixel, intrinsics, pose, plane_height)
    if centre is None:
        return None
    u, v = pixel
    cols = []
    for du, dv in ((_DU_PX, 0.0), (0.0, _DU_PX)):
        a = ground_point((u + du, v + dv), intrinsics, pose, plane_height)
        b = ground_point((u - du, v - dv), intrinsics, pose, plane_height)
        if a is None or b is None:
            return None
        cols.append((a - b) / (2.0 * _DU_PX))
    jac = np.stack(cols, axis=1)  # d(x, y) / d(u, v), m per pixel
    return GroundMeasurement(timestamp, centre, noise_px * noise_px * (jac @ jac.T))


def project_ground(point_xy: FloatArray, intrinsics: CameraIntrinsics, pose: Pose,
                   plane_height: float = 0.0) -> tuple[float, float] | None:
    """Pixel (u, v) of the world point (x, y, plane_height), anywhere on the image plane
    (inside the image or not); None when it lies behind the camera."""
    return _GroundProjector(intrinsics, pose, plane_height)(point_xy)


def project_covariance(point_xy: FloatArray, covariance: FloatArray,
                       intrinsics: CameraIntrinsics, pose: Pose, plane_height: float = 0.0
                       ) -> tuple[tuple[float, float], FloatArray] | None:
    """Pixel of a ground point and its 2x2 covariance (pixels^2) from the point's world
    covariance (m^2); None when the point or its neighbourhood is behind the camera."""
    project = _GroundProjector(intrinsics, pose, plane_height)
    centre = project(point_xy)
    if centre is None:
        return None
    cols = []
    for d in (np.array([_DX_M, 0.0]), np.array([0.0, _DX_M])):
        a = project(point_xy + d)
        b = project(point_xy - d)
        if a is None or b is None:
            return None
        cols.append((np.array(a) - np.array(b)) / (2.0 * _DX_M))
    jac = np.stack(cols, axis=1)  # d(u, v) / d(x, y), pixels per metre
    return centre, jac @ covariance @ jac.T


class _GroundProjector:
    """Points of the plane z = plane_height to pixels for one camera pose: the rotation
    is taken from the quaternion once for the five points of a Jacobian."""

    def __init__(self, intrinsics: CameraIntrinsics, pose: Pose, plane_height: float) -> None:
        self._k = intrinsics
        self._r_cw = pose.rotation().T
        self._position = pose.position
        self._z = plane_height

    def __call__(self, point_xy: FloatArray) -> tuple[float, float] | None:
        p_w = np.array([point_xy[0], point_xy[1], self._z])
        x, y, z = (self._r_cw @ (p_w - self._position)).tolist()
        if z <= 1e-6:
            return None
        k = self._k
        return k.fx * x / z + k.cx, k.fy * y / z + k.cy


def pixels_per_metre(point_xy: FloatArray, intrinsics: CameraIntrinsics, pose: Pose,
                     plane_height: float = 0.0) -> float | None:
    """Ground scale at a point: pixels per metre (the mean of the projection's two
    singular values); None when the point is behind the camera."""
    got = ground_scale(point_xy, intrinsics, pose, plane_height)
    return None if got is None else got[1]


def ground_scale(point_xy: FloatArray, intrinsics: CameraIntrinsics, pose: Pose,
                 plane_height: float = 0.0) -> tuple[tuple[float, float], float] | None:
    """The pixel of a ground point (`project_ground`) and the ground scale there
    (`pixels_per_metre`), from one projection; None when it is behind the camera."""
    got = project_covariance(point_xy, np.eye(2), intrinsics, pose, plane_height)
    if got is None:
        return None
    return got[0], float(np.sqrt(np.linalg.eigvalsh(got[1])).mean())
