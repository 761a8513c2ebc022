"""Servo math: tilt correction, filter, P and PID, clamps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_core.config import ServoConfig
from fan_core.control.servo import (
    CameraMount,
    LowPassFilter,
    Servo,
    ground_offset,
    ground_offset_untilted,
)
from fan_core.types import CameraIntrinsics, Pose, matrix_to_quat, quat_to_matrix

K = CameraIntrinsics.from_fovy(60.0, 320, 240)


def _quat_axis_angle(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * a])


def _body_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    r = (quat_to_matrix(_quat_axis_angle((0, 0, 1), yaw))
         @ quat_to_matrix(_quat_axis_angle((0, 1, 0), pitch))
         @ quat_to_matrix(_quat_axis_angle((1, 0, 0), roll)))
    return matrix_to_quat(r)


def _project(point_w: np.ndarray, pose: Pose) -> tuple[float, float]:
    p_cam = pose.rotation().T @ (point_w - pose.position)
    uv = K.project(p_cam[None])[0]
    return float(uv[0]), float(uv[1])


@pytest.mark.parametrize("roll,pitch,yaw", [
    (0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.0, -0.15, 0.0), (0.08, 0.12, 1.2), (-0.2, 0.1, -2.5),
])
def test_tilt_corrected_offset_recovers_true_ground_offset(roll, pitch, yaw):
    mount = CameraMount.downward()
    body = np.array([1.0, -2.0, 4.0])
    pose = mount.camera_pose(body, _body_quat(roll, pitch, yaw))
    target = np.array([1.6, -1.7, 0.0])
    offset = ground_offset(_project(target, pose), K, pose)
    assert offset is not None
    np.testing.assert_allclose(offset, target[:2] - body[:2], atol=1e-6)


def test_untilted_approximation_errs_under_tilt_and_matches_when_level():
    mount = CameraMount.downward()
    body = np.array([0.0, 0.0, 4.0])
    target = np.array([0.5, 0.3, 0.0])
    level = mount.camera_pose(body, _body_quat(0, 0, 0.7))
    approx = ground_offset_untilted(_project(target, level), K, 0.7, 4.0)
    np.testing.assert_allclose(approx, target[:2], atol=1e-6)
    tilted = mount.camera_pose(body, _body_quat(0.0, 0.1, 0.7))
    approx = ground_offset_untilted(_project(target, tilted), K, 0.7, 4.0)
    # A 0.1 rad pitch at 4 m moves the naive estimate by ~0.4 m.
    assert np.linalg.norm(approx - target[:2]) > 0.3


def test_downward_mount_image_top_is_vehicle_nose():
    pose = CameraMount.downward().camera_pose(np.array([0.0, 0.0, 5.0]), _body_quat(0, 0, 0))
    u, v = _project(np.array([1.0, 0.0, 0.0]), pose)  # 1 m ahead (east, yaw 0)
    assert u == pytest.approx(K.cx) and v < K.cy
    u, v = _project(np.array([0.0, -1.0, 0.0]), pose)  # 1 m to the right
    assert u > K.cx and v == pytest.approx(K.cy)


def test_offset_is_none_when_ray_misses_plane():
    pose = Pose(np.array([0.0, 0.0, 4.0]), _body_quat(0, 0, 0))  # camera z along world x
    assert ground_offset((K.cx, K.cy), K, pose) is None


def test_target_height_shortens_offset():
    pose = CameraMount.downward().camera_pose(np.array([0.0, 0.0, 4.0]), _body_quat(0, 0, 0))
    target = np.array([1.0, 0.5, 1.5])
    offset = ground_offset(_project(target, pose), K, pose, plane_height=1.5)
    np.testing.assert_allclose(offset, target[:2], atol=1e-6)


def test_low_pass_step_response_matches_first_order():
    lp = LowPassFilter(cutoff_hz=1.0)
    tau = 1.0 / (2 * math.pi)
    lp.update(np.zeros(2), 0.0)
    dt, t, y = 0.001, 0.0, np.zeros(2)
    while t < tau - 1e-9:
        t += dt
        y = lp.update(np.ones(2), t)
    assert y[0] == pytest.approx(1 - math.exp(-1), abs=2e-3)  # 63 % after one time constant


def test_low_pass_rejects_bad_cutoff():
    with pytest.raises(ValueError, match="cutoff_hz"):
        LowPassFilter(0.0)


def test_p_servo_is_proportional_and_clamped():
    servo = Servo(ServoConfig(kind="p", kp=0.8, filter_cutoff_hz=1e6, max_speed_mps=2.0,
                                max_accel_mps2=1e6))
    np.testing.assert_allclose(servo.update(np.array([1.0, -0.5]), 0.0), [0.8, -0.4])
    v = servo.update(np.array([10.0, 0.0]), 0.1)
    assert np.linalg.norm(v) == pytest.approx(2.0)


def test_pid_integral_removes_steady_lag_and_is_clamped():
    cfg = ServoConfig(kind="pid", kp=1.0, ki=0.5, kd=0.0, integral_limit=0.4,
                      filter_cutoff_hz=1e6, max_speed_mps=10.0, max_accel_mps2=1e6)
    servo = Servo(cfg)
    for k in range(200):
        v = servo.update(np.array([1.0, 0.0]), k * 0.05)
    assert np.linalg.norm(servo.integral) == pytest.approx(0.4)
    assert v[0] == pytest.approx(1.0 + 0.5 * 0.4)


def test_pid_derivative_damps_approach():
    cfg = ServoConfig(kind="pid", kp=1.0, ki=0.0, kd=0.5, filter_cutoff_hz=1e6,
                      max_accel_mps2=1e6)
    servo = Servo(cfg)
    servo.update(np.array([1.0, 0.0]), 0.0)
    v = servo.update(np.array([0.9, 0.0]), 0.1)  # closing at 1 m/s
    assert v[0] == pytest.approx(0.9 - 0.5, abs=1e-4)


def test_pause_resets_derivative_and_output():
    cfg = ServoConfig(kind="pid", kp=1.0, kd=1.0, filter_cutoff_hz=2.0)
    servo = Servo(cfg)
    servo.update(np.array([1.0, 0.0]), 0.0)
    servo.pause(1.0)
    # No derivative kick from the jump to a far error after the pause; the filter
    # starts from zero, so the first command after reacquisition is small.
    v = servo.update(np.array([-3.0, 0.0]), 1.05)
    assert -1.3 < v[0] < 0.0


def test_slew_limit_bounds_acceleration():
    servo = Servo(ServoConfig(kp=1.0, filter_cutoff_hz=1e6, max_speed_mps=10.0,
                              max_accel_mps2=2.0))
    servo.pause(0.0)  # from rest
    outputs = [servo.update(np.array([3.0, 0.0]), 0.1 * k)[0] for k in range(1, 21)]
    steps = np.diff([0.0, *outputs])
    assert np.all(steps <= 2.0 * 0.1 + 1e-9)
    assert outputs[9] == pytest.approx(2.0) and outputs[-1] == pytest.approx(3.0)


@pytest.mark.parametrize("kind", ["p", "pid"])
@pytest.mark.parametrize("feedforward", [True, False])
def test_feedforward_adds_the_target_velocity_for_both_controllers(kind, feedforward):
    cfg = ServoConfig(kind=kind, kp=1.5, ki=0.5, feedforward=feedforward,
                      filter_cutoff_hz=1e6, max_accel_mps2=1e6)
    servo = Servo(cfg)
    v = servo.update(np.array([0.2, 0.0]), 0.0, feedforward=np.array([1.0, -0.4]))
    base = 1.5 * 0.2  # the P term (no integral yet on the first call)
    expected = [base + 1.0, -0.4] if feedforward else [base, 0.0]
    np.testing.assert_allclose(v, expected, atol=1e-9)


def test_integral_is_frozen_while_a_limit_holds_the_command_back():
    cfg = ServoConfig(kind="pid", kp=1.0, ki=1.0, integral_limit=5.0, filter_cutoff_hz=1e6,
                      max_speed_mps=10.0, max_accel_mps2=1e6)
    servo = Servo(cfg)

    def capped(command):
        return np.minimum(command, 0.5)  # e.g. the tilt budget refusing to go faster

    for k in range(40):
        v = servo.update(np.array([2.0, 0.0]), 0.05 * k, limit=capped)
    assert v[0] == pytest.approx(0.5)
    assert np.linalg.norm(servo.integral) == pytest.approx(0.0)
    for k in range(40, 80):  # unlimited: the integral learns again
        servo.update(np.array([0.2, 0.0]), 0.05 * k)
    assert servo.integral[0] == pytest.approx(0.2 * 0.05 * 40, rel=1e-6)


def test_with_feedforward_the_integral_learns_only_small_errors():
    cfg = ServoConfig(kind="pid", kp=1.0, ki=1.0, integral_limit=5.0, integral_band_m=0.5,
                      filter_cutoff_hz=1e6, max_speed_mps=10.0, max_accel_mps2=1e6)
    ff = np.zeros(2)
    with_ff, without = Servo(cfg), Servo(cfg.model_copy(update={"feedforward": False}))
    for k in range(20):  # a 1 m approach: a transient, beyond the band
        with_ff.update(np.array([1.0, 0.0]), 0.05 * k, feedforward=ff)
        without.update(np.array([1.0, 0.0]), 0.05 * k, feedforward=ff)
    assert np.linalg.norm(with_ff.integral) == 0.0
    assert without.integral[0] == pytest.approx(0.05 * 19)  # no feedforward: the lag
    for k in range(20, 40):  # a residual within the band is learnt
        with_ff.update(np.array([0.2, 0.0]), 0.05 * k, feedforward=ff)
    assert with_ff.integral[0] == pytest.approx(0.2 * 0.05 * 20)
