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
    turn_feedforward,
)
from fan_core.estimation.target_filter import FilterParams, GroundMeasurement, TargetFilter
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


def test_turn_feedforward_turns_the_led_velocity_by_the_turn_rate():
    v, a = np.array([2.0, 0.0]), np.array([0.0, 4.0])  # a left turn at 2 rad/s
    straight = turn_feedforward(v, a, lead_s=0.5, turn_s=0.0)
    np.testing.assert_allclose(straight, [2.0, 2.0])  # velocity + lead x acceleration
    turned = turn_feedforward(v, a, lead_s=0.5, turn_s=0.25)
    # 0.25 s of the lead across the path is taken by the turn: (2, 2 - 0.25 x 4), turned
    # by 2 rad/s x 0.25 s
    c, s = math.cos(0.5), math.sin(0.5)
    np.testing.assert_allclose(turned, [2.0 * c - 1.0 * s, 2.0 * s + 1.0 * c], atol=1e-12)
    # in a gentle turn it is the straight lead, to first order in the turn rate
    gentle = np.array([0.0, 0.1])
    np.testing.assert_allclose(turn_feedforward(v, gentle, 0.5, 0.25), v + 0.5 * gentle,
                               atol=1e-3)
    # along a straight (acceleration along the velocity) nothing is turned
    np.testing.assert_allclose(turn_feedforward(v, np.array([3.0, 0.0]), 0.5, 0.4), [3.5, 0.0])
    # at rest, a noisy acceleration turns almost nothing (the rate fades out with speed)
    slow = turn_feedforward(np.array([0.05, 0.0]), np.array([0.0, 0.5]), 0.5, 0.4)
    np.testing.assert_allclose(slow, [0.05, 0.25], atol=0.02)


def _circle_error(turn_s: float, speed: float, radius: float, noise: float = 0.03,
                  told: float | None = None) -> float:
    """Mean ground distance to a target circling at `speed`, followed through the
    estimator (30 Hz, `noise` m of measurement noise, the estimator told `told`, by
    default the truth) and a P servo (kp 1.5) by a vehicle that answers a command 0.1 s
    late, critically damped at 6 rad/s (the simulated quadrotor's velocity response,
    fitted to its closed-loop trace on a 2.5 m/s car), from 3 s to 12 s."""
    rng = np.random.default_rng(0)
    f = TargetFilter(FilterParams())
    servo = Servo(ServoConfig(kp=1.5, max_speed_mps=4.0))
    lead_s = servo.config.feedforward_lead_s
    rate, dt, delay, wn = speed / radius, 0.005, 0.1, 6.0
    p, v = np.array([radius, 0.0]), np.array([0.0, speed])  # start on the target
    dv = np.zeros(2)
    sent: list[tuple[float, np.ndarray]] = [(-1.0, v.copy())]
    errors = []
    for k in range(int(12.0 / dt)):
        t = k * dt
        x = radius * np.array([math.cos(rate * t), math.sin(rate * t)])
        if k % round(1 / (30 * dt)) == 0:
            m = GroundMeasurement(t, x + rng.normal(0.0, noise, 2),
                                  (noise if told is None else told) ** 2 * np.eye(2))
            if f.initialized:
                f.update(m)
            else:
                f.initialize(m, velocity=v)
            est = f.estimate()
            ff = turn_feedforward(est.velocity, est.acceleration, lead_s, turn_s)
            sent.append((t, servo.update(est.position - p, t, feedforward=ff)))
        command = [c for tc, c in sent if tc <= t - delay][-1]
        dv = dv + (wn * wn * (command - v) - 2.0 * wn * dv) * dt
        v = v + dv * dt
        p = p + v * dt
        if t >= 3.0:
            errors.append(float(np.linalg.norm(x - p)))
    return float(np.mean(errors))


@pytest.mark.parametrize("speed,radius,bound_m", [(3.0, 2.0, 0.8), (3.0, 3.0, 0.5),
                                                  (2.5, 1.5, 0.85)])
def test_the_feedforward_led_along_the_turn_keeps_a_circling_target(speed, radius, bound_m):
    """A target circling at 2.5-3 m/s: with the straight lead alone (turn_s = 0) the
    vehicle turns late and flies a wider circle; led along the turn (the default 0.4 s)
    it stays closer. Measured (m, straight -> turned): 3 m/s on 2 m 0.91 -> 0.75, on 3 m
    0.54 -> 0.44, 2.5 m/s on 1.5 m 0.93 -> 0.79 (the closed loop gains more:
    docs/tracking.md, *Feedforward*)."""
    turn_s = 0.4
    straight, turned = _circle_error(0.0, speed, radius), _circle_error(turn_s, speed, radius)
    assert straight > bound_m  # the mechanism, not the set-up, meets the bound
    assert turned < bound_m
    assert turned < 0.87 * straight


@pytest.mark.parametrize("speed,radius", [(3.0, 2.0), (3.0, 3.0), (2.5, 1.5)])
def test_the_feedforward_on_the_measured_noise_keeps_a_circling_target_closer(speed, radius):
    """A clean mask's centroid moves 2 mm from frame to frame while the noise model says
    2-4 cm (what the gates need for the worst frames): told the model's noise, the
    estimate follows the turn late; told the measured noise (the follower's
    `feedforward_measured_noise`), the feedforward keeps the target 3-5x closer.
    Measured (m, told 2 cm -> told the truth): 0.57 -> 0.13, 0.33 -> 0.06, 0.61 -> 0.12."""
    told_model = _circle_error(0.4, speed, radius, noise=0.002, told=0.02)
    told_truth = _circle_error(0.4, speed, radius, noise=0.002)
    assert told_truth < 0.15
    assert told_truth < 0.3 * told_model


def _plan_targets(n: int, start: float = 0.0, speed: float = 1.0, step: float = 0.1):
    return [(np.array([start + speed * step * (i + 1), 0.0]), np.array([speed, 0.0]))
            for i in range(n)]


def test_a_plan_along_a_target_at_constant_speed_is_that_speed() -> None:
    servo = Servo(ServoConfig(kp=1.5, feedforward=True))
    knots = servo.plan(np.zeros(2), np.array([1.0, 0.0]), np.array([1.0, 0.0]),
                       _plan_targets(10), 0.1)
    np.testing.assert_allclose(knots, np.tile([1.0, 0.0], (10, 1)), atol=1e-9)


def test_a_plan_closes_an_offset_as_the_p_servo_would() -> None:
    """A target at rest 2 m ahead, the vehicle at rest: the commands fall as the rolled-
    out vehicle closes in, within the speed clamp and the slew limit."""
    cfg = ServoConfig(kp=1.5, feedforward=False, max_speed_mps=2.0, max_accel_mps2=4.0,
                      velocity_time_constant_s=0.3)
    knots = Servo(cfg).plan(np.zeros(2), np.zeros(2), np.array([2.0, 0.0]),
                            _plan_targets(30, start=2.0, speed=0.0), 0.1)
    speeds = knots[:, 0]
    assert np.all(speeds <= 2.0 + 1e-9) and np.all(np.abs(knots[:, 1]) < 1e-12)
    assert np.all(np.abs(np.diff(speeds)) <= 4.0 * 0.1 + 1e-9)
    assert speeds[-1] < 0.3 * speeds[0]  # closing in: 2.0 -> 0.24 m/s over 3 s
    flown = 0.1 * np.cumsum(speeds)
    assert flown[-1] < 2.3  # no large overshoot of the 2 m


def test_a_plan_limit_applies_to_every_command() -> None:
    servo = Servo(ServoConfig(kp=1.5, feedforward=True))
    knots = servo.plan(np.zeros(2), np.zeros(2), np.zeros(2), _plan_targets(5, speed=2.0),
                       0.1, limit=lambda c, here, v, target: np.minimum(c, 0.5))
    assert np.all(knots <= 0.5)
