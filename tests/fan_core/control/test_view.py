"""The tilt budget: accelerations that would throw the target out of the image are cut."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_core.control.servo import CameraMount
from fan_core.control.view import GRAVITY, ViewBudget, attitude_for_acceleration
from fan_core.types import CameraIntrinsics, matrix_to_quat


@pytest.mark.parametrize("accel,yaw", [((0.0, 0.0), 0.0), ((3.0, 0.0), 0.5),
                                       ((-2.0, 4.0), -2.0)])
def test_attitude_thrusts_along_the_acceleration_and_keeps_the_heading(accel, yaw):
    r = attitude_for_acceleration(np.array(accel), yaw)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    thrust = np.array([accel[0], accel[1], GRAVITY])
    np.testing.assert_allclose(r[:, 2], thrust / np.linalg.norm(thrust), atol=1e-12)
    # PX4's construction from thrust and yaw: body y is perpendicular to the heading.
    heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    assert r[:, 1] @ heading == pytest.approx(0.0, abs=1e-12)
    assert r[:, 0] @ heading > 0.0


def _pixel(k, budget, target, position, yaw, accel):
    """The target's pixel at the attitude of `accel`, as the follower's camera sees it."""
    r = attitude_for_acceleration(accel, yaw)
    pose = budget.mount.camera_pose(position, matrix_to_quat(r))
    p = pose.rotation().T @ (target - pose.position)
    return k.project(p[None])[0]


@pytest.mark.parametrize("width,height", [(320, 240), (640, 480), (1280, 720)])
def test_acceleration_towards_a_target_near_the_edge_is_cut_to_keep_it_in_view(width, height):
    k = CameraIntrinsics.from_fovy(60.0, width, height)
    budget = ViewBudget(k, CameraMount.downward(), margin=0.05, time_constant_s=0.4)
    position, yaw = np.array([0.0, 0.0, 4.0]), 0.0  # facing east: image top = east
    target = np.array([1.7, 0.0, 0.0])  # 1.7 m ahead: 0.74 of the half-height
    v = np.zeros(2)
    wanted = np.array([3.0, 0.0])  # 7.5 m/s^2 towards it: 37 degrees of pitch
    got = budget.limit(wanted, v, target, position, yaw)
    assert 0.0 < got[0] < 1.5 and got[1] == pytest.approx(0.0, abs=1e-9)
    u, vv = _pixel(k, budget, target, position, yaw, (got - v) / 0.4)
    assert 0.0 <= vv <= height  # kept in the image (the full command loses it)
    assert abs(vv - height / 2) <= 0.95 * height / 2 + 1e-6
    u_all, v_all = _pixel(k, budget, target, position, yaw, (wanted - v) / 0.4)
    assert v_all < 0.0
    # The same geometry gives the same cut at any resolution (the margin is a fraction).
    ref = ViewBudget(CameraIntrinsics.from_fovy(60.0, 320, 240), CameraMount.downward(),
                     0.05, 0.4).limit(wanted, v, target, position, yaw)
    assert got[0] == pytest.approx(ref[0], abs=0.031)  # one of the eleven scales of 3 m/s


def test_centred_target_braking_and_a_target_out_of_view_are_not_limited():
    k = CameraIntrinsics.from_fovy(60.0, 320, 240)
    budget = ViewBudget(k, CameraMount.downward())
    position = np.array([0.0, 0.0, 4.0])
    centred = np.array([0.0, 0.0, 0.0])
    np.testing.assert_allclose(budget.limit(np.array([1.0, -0.5]), np.zeros(2), centred,
                                            position, 0.3), [1.0, -0.5])
    # Braking away from a target ahead tilts the camera towards it: allowed.
    ahead = np.array([1.7, 0.0, 0.0])
    np.testing.assert_allclose(budget.limit(np.array([0.0, 0.0]), np.array([2.0, 0.0]), ahead,
                                            position, 0.0), [0.0, 0.0])
    # Out of the image whatever the vehicle does: catching up is what brings it back.
    behind = np.array([-6.0, 0.0, 0.0])
    np.testing.assert_allclose(budget.limit(np.array([-3.0, 0.0]), np.zeros(2), behind,
                                            position, 0.0), [-3.0, 0.0])


def test_on_a_stabilised_gimbal_the_tilt_costs_nothing_within_its_travel():
    from fan_core.control.mount import Gimbal

    k = CameraIntrinsics.from_fovy(60.0, 320, 240)
    position, target = np.array([0.0, 0.0, 4.0]), np.array([1.7, 0.0, 0.0])
    wanted = np.array([3.0, 0.0])  # 37 degrees of pitch
    rigid = ViewBudget(k, CameraMount.downward()).limit(wanted, np.zeros(2), target,
                                                       position, 0.0)
    wide = ViewBudget(k, CameraMount.downward(gimbal=Gimbal(pitch_limit=math.radians(45.0))))
    narrow = ViewBudget(k, CameraMount.downward(gimbal=Gimbal(pitch_limit=math.radians(10.0))))
    assert wide.limit(wanted, np.zeros(2), target, position, 0.0)[0] == pytest.approx(3.0)
    cut = narrow.limit(wanted, np.zeros(2), target, position, 0.0)[0]
    assert rigid[0] < cut < 3.0  # beyond the travel, the rest of the tilt is budgeted
