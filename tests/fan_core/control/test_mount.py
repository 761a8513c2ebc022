"""The camera mount: rigid, or on a stabilised roll / pitch gimbal with limits and lag."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_core.control.mount import Gimbal, GimbalModel, GimbalState
from fan_core.control.servo import CameraMount
from fan_core.estimation.vehicle_history import VehicleHistory
from fan_core.geometry import euler_to_quat
from fan_core.types import VehicleState, matrix_to_quat


def _attitude(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    r, p, y = (math.radians(v) for v in (roll_deg, pitch_deg, yaw_deg))
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), \
        math.cos(y), math.sin(y)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return matrix_to_quat(rz @ ry @ rx)


def _off_nadir_deg(mount: CameraMount, q: np.ndarray,
                   angles: tuple[float, float] | None = None) -> float:
    axis = mount.camera_pose(np.zeros(3), q, angles).rotation()[:, 2]  # optical axis
    return math.degrees(math.acos(max(-1.0, min(1.0, -float(axis[2])))))


@pytest.mark.parametrize(("roll", "pitch", "yaw"), [
    (0.0, 15.0, 0.0), (0.0, -15.0, 70.0), (15.0, 0.0, -120.0), (10.0, 12.0, 33.0),
    (-20.0, 25.0, 180.0),
])
def test_gimbal_points_at_nadir_under_tilt_within_travel(roll: float, pitch: float,
                                                         yaw: float) -> None:
    q = _attitude(roll, pitch, yaw)
    gimbaled = CameraMount.downward(gimbal=Gimbal())
    rigid = CameraMount.downward()
    assert _off_nadir_deg(gimbaled, q) < 1.0
    assert _off_nadir_deg(rigid, q) > 9.9  # what the gimbal takes out
    # And the heading follows the body's yaw: image top = the nose's direction.
    up = -gimbaled.camera_pose(np.zeros(3), q).rotation()[:, 1]
    assert math.degrees(math.atan2(up[1], up[0])) == pytest.approx(
        (yaw + 180.0) % 360.0 - 180.0, abs=1e-6)


@pytest.mark.parametrize(("pitch", "limit", "residual"), [
    (40.0, 30.0, 10.0), (-50.0, 20.0, 30.0), (30.0, 30.0, 0.0), (25.0, 0.0, 25.0),
])
def test_gimbal_saturates_at_its_travel_limit(pitch: float, limit: float,
                                              residual: float) -> None:
    mount = CameraMount.downward(gimbal=Gimbal(pitch_limit=math.radians(limit)))
    assert _off_nadir_deg(mount, _attitude(0.0, pitch, 0.0)) == pytest.approx(
        residual, abs=1e-6)


def test_gimbal_lags_with_its_time_constant() -> None:
    gimbal = Gimbal(time_constant_s=0.1)
    state = GimbalState(gimbal)
    q = _attitude(0.0, 20.0, 0.0)
    dt = 0.004
    for _ in range(25):  # one time constant
        state.step(q, dt)
    assert state.angles[1] / math.radians(-20.0) == pytest.approx(1 - math.exp(-1), abs=1e-9)
    for _ in range(500):
        state.step(q, dt)
    assert state.angles[1] == pytest.approx(math.radians(-20.0), abs=1e-9)
    instant = GimbalState(Gimbal(time_constant_s=0.0))
    assert instant.step(q, dt)[1] == pytest.approx(math.radians(-20.0))


def test_rigid_mount_ignores_angles() -> None:
    q = _attitude(5.0, -7.0, 40.0)
    rigid = CameraMount.downward(offset=(0.0, 0.0, -0.04))
    a = rigid.camera_pose(np.array([1.0, 2.0, 3.0]), q)
    b = rigid.camera_pose(np.array([1.0, 2.0, 3.0]), q, (0.3, 0.2))
    np.testing.assert_allclose(a.quaternion, b.quaternion)
    np.testing.assert_allclose(a.position, b.position)


@pytest.mark.parametrize("bad", [
    {"roll_limit": -0.1}, {"pitch_limit": 2.0}, {"time_constant_s": -1.0}])
def test_bad_gimbal_is_refused(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="Gimbal"):
        Gimbal(**bad)


def test_the_modelled_joints_lag_the_attitude_as_the_gimbal_does():
    """A body pitching at 2 Hz (+-10 deg), the gimbal stepped at the physics rate (4 ms):
    the model, told the attitude at 30 Hz only, gives its angles within 0.2 deg at any
    moment; where the joints would settle is off by degrees."""
    gimbal = Gimbal(time_constant_s=0.05)

    def attitude(t: float) -> np.ndarray:
        return euler_to_quat(0.0, math.radians(10.0) * math.sin(4 * math.pi * t), 0.5)

    truth = GimbalState(gimbal, attitude(0.0))
    history, model = VehicleHistory(), GimbalModel(gimbal)
    worst_model = worst_settled = 0.0
    for k in range(1, 751):  # 3 s
        t = 0.004 * k
        truth.step(attitude(t), 0.004)
        if k % 8 == 0:  # a telemetry sample every 32 ms
            history.add(VehicleState(t, np.zeros(3), np.zeros(3), attitude(t)))
            model.advance(t, lambda s: history.at(s).quaternion)
        if k > 250 and k % 8 == 4:  # between samples
            got = model.angles_at(t, lambda s: history.at(s).quaternion)
            worst_model = max(worst_model, abs(got[1] - truth.angles[1]))
            worst_settled = max(worst_settled,
                                abs(gimbal.command(attitude(t))[1] - truth.angles[1]))
    assert math.degrees(worst_model) < 0.2
    assert math.degrees(worst_settled) > 2.0
