"""Between pixels and the ground: measurements and their covariance, projections."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_core.control.servo import CameraMount
from fan_core.estimation.measurement import (
    ground_measurement,
    ground_point,
    ground_points,
    pixels_per_metre,
    project_covariance,
    project_ground,
)
from fan_core.types import CameraIntrinsics, matrix_to_quat, quat_to_matrix


def _pose(position, roll=0.0, pitch=0.0, yaw=0.0):
    def rot(axis, a):
        c, s = math.cos(a), math.sin(a)
        if axis == "x":
            return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        if axis == "y":
            return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])

    r = rot("z", yaw) @ rot("y", pitch) @ rot("x", roll)
    return CameraMount.downward().camera_pose(np.asarray(position, float), matrix_to_quat(r))


@pytest.mark.parametrize("width,height", [(320, 240), (640, 480), (1280, 720)])
@pytest.mark.parametrize("roll,pitch,yaw", [(0, 0, 0), (0.2, -0.1, 0.7), (-0.3, 0.25, -2.0)])
def test_round_trip_and_covariance_scale(width, height, roll, pitch, yaw):
    k = CameraIntrinsics.from_fovy(60.0, width, height)
    pose = _pose([1.0, -2.0, 4.0], roll, pitch, yaw)
    target = np.array([1.4, -1.5])
    uv = project_ground(target, k, pose)
    assert uv is not None
    m = ground_measurement(uv, 3.0, k, pose, 0.0, noise_px=1.0)
    assert m is not None and m.timestamp == 3.0
    np.testing.assert_allclose(m.position, target, atol=1e-9)
    # Mapping the measurement covariance back gives the pixel noise again (1 px, isotropic).
    got = project_covariance(m.position, m.covariance, k, pose)
    assert got is not None
    np.testing.assert_allclose(got[0], uv, atol=1e-6)
    np.testing.assert_allclose(got[1], np.eye(2), atol=2e-3)


def test_covariance_grows_with_range_and_pixels_per_metre_at_nadir():
    k = CameraIntrinsics.from_fovy(60.0, 320, 240)
    centre = (160.0, 120.0)
    low = ground_measurement(centre, 0.0, k, _pose([0, 0, 4.0]), 0.0, 1.0)
    high = ground_measurement(centre, 0.0, k, _pose([0, 0, 8.0]), 0.0, 1.0)
    assert low is not None and high is not None
    # One pixel at 4 m is h / f on the ground; at 8 m twice that (variance x4).
    assert math.sqrt(low.covariance[0, 0]) == pytest.approx(4.0 / k.fx, rel=1e-3)
    assert high.covariance[0, 0] / low.covariance[0, 0] == pytest.approx(4.0, rel=1e-3)
    assert pixels_per_metre(np.zeros(2), k, _pose([0, 0, 4.0])) == pytest.approx(k.fx / 4.0,
                                                                                 rel=1e-4)
    # A plane at the target's height is closer: more pixels per metre.
    assert pixels_per_metre(np.zeros(2), k, _pose([0, 0, 4.0]), 1.5) == pytest.approx(
        k.fx / 2.5, rel=1e-4)


def test_oblique_ray_gives_an_elongated_covariance():
    k = CameraIntrinsics.from_fovy(60.0, 320, 240)
    pose = _pose([0, 0, 4.0], pitch=0.5)
    ratios = []
    for v in (5.0, 235.0):  # one of the two edges looks about 55 degrees off the vertical
        m = ground_measurement((160.0, v), 0.0, k, pose, 0.0, 1.0)
        assert m is not None
        ev = np.linalg.eigvalsh(m.covariance)
        ratios.append(ev[1] / ev[0])
    assert max(ratios) > 2.0  # range std / cross-range std = 1 / cos(angle)


def test_rays_that_miss_the_plane_and_points_behind_the_camera():
    k = CameraIntrinsics.from_fovy(60.0, 320, 240)
    level = _pose([0, 0, 4.0])
    assert ground_measurement((160.0, 120.0), 0.0, k, level, 5.0, 1.0) is None  # below it
    upside_down = CameraMount.downward().camera_pose(
        np.array([0.0, 0, 4.0]), matrix_to_quat(quat_to_matrix(
            np.array([0.0, 1.0, 0.0, 0.0]))))
    assert project_ground(np.zeros(2), k, upside_down) is None
    assert pixels_per_metre(np.zeros(2), k, upside_down) is None


@pytest.mark.parametrize("roll,pitch,yaw", [(0, 0, 0), (0.2, -0.1, 0.7), (-0.3, 0.25, -2.0)])
def test_ground_points_are_ground_point_of_each_pixel(roll, pitch, yaw):
    k = CameraIntrinsics.from_fovy(60.0, 320, 240)
    pose = _pose([1.0, -2.0, 4.0], roll, pitch, yaw)
    pixels = np.array([[0.0, 0.0], [160.0, 120.0], [319.0, 17.0], [42.5, 239.0]])
    got = ground_points(pixels, k, pose, 0.3)
    for row, pixel in zip(got, pixels, strict=True):
        one = ground_point((float(pixel[0]), float(pixel[1])), k, pose, 0.3)
        assert one is not None
        np.testing.assert_allclose(row, one, atol=1e-9)


def test_ground_points_that_miss_the_plane_are_nan():
    k = CameraIntrinsics.from_fovy(60.0, 320, 240)
    tilted = _pose([0.0, 0.0, 4.0], pitch=-1.2)  # the top of the image above the horizon
    got = ground_points(np.array([[160.0, 0.0], [160.0, 239.0]]), k, tilted)
    assert np.isnan(got[0]).all() and np.isfinite(got[1]).all()
    assert np.isnan(ground_points(np.array([[160.0, 120.0]]), k, _pose([0, 0, 4.0]), 5.0)).all()
