"""ENU/FLU <-> NED/FRD conversions at the MAVLink boundary."""

from __future__ import annotations

import numpy as np
import pytest

from fan_core.types import matrix_to_quat, quat_to_matrix, quat_to_yaw
from fan_core.vehicle.frames import (
    enu_to_ned,
    euler_to_quat,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
    quat_enu_flu_to_ned_frd,
    quat_ned_frd_to_enu_flu,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)


def test_vectors() -> None:
    assert enu_to_ned([1.0, 2.0, 3.0]) == pytest.approx([2.0, 1.0, -3.0])
    assert ned_to_enu(enu_to_ned([0.3, -0.7, 1.1])) == pytest.approx([0.3, -0.7, 1.1])
    assert frd_to_flu([1.0, 2.0, 3.0]) == pytest.approx([1.0, -2.0, -3.0])


@pytest.mark.parametrize(("enu_deg", "ned_deg"), [(0, 90), (90, 0), (180, -90), (-90, 180)])
def test_yaw(enu_deg: float, ned_deg: float) -> None:
    got = np.rad2deg(yaw_enu_to_ned(np.deg2rad(enu_deg)))
    assert (got - ned_deg + 180) % 360 - 180 == pytest.approx(0.0, abs=1e-9)
    back = np.rad2deg(yaw_ned_to_enu(np.deg2rad(ned_deg)))
    assert (back - enu_deg + 180) % 360 - 180 == pytest.approx(0.0, abs=1e-9)


def test_level_heading_east() -> None:
    # An FLU body facing east in ENU is the identity; in NED/FRD it is yaw +90 deg.
    q = quat_enu_flu_to_ned_frd(np.array([1.0, 0.0, 0.0, 0.0]))
    assert q == pytest.approx(euler_to_quat(0.0, 0.0, np.pi / 2))


def test_attitude_round_trip_and_axes() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        assert quat_ned_frd_to_enu_flu(quat_enu_flu_to_ned_frd(q)) == pytest.approx(q, abs=1e-9)
        assert matrix_to_quat(quat_to_matrix(q)) == pytest.approx(q, abs=1e-9)
    # Nose up 10 deg while facing north: the FLU body x (forward) points north and up.
    q_ned = euler_to_quat(0.0, np.deg2rad(10.0), 0.0)
    r = quat_to_matrix(quat_ned_frd_to_enu_flu(q_ned))
    assert r[:, 0] == pytest.approx([0.0, np.cos(np.deg2rad(10)), np.sin(np.deg2rad(10))])
    assert quat_to_yaw(quat_ned_frd_to_enu_flu(q_ned)) == pytest.approx(np.pi / 2)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_a_non_finite_component_stays_in_its_axis(bad: float, axis: int) -> None:
    v = np.array([0.5, -1.5, 2.5])
    v[axis] = bad
    for convert, swaps in ((enu_to_ned, True), (ned_to_enu, True), (flu_to_frd, False),
                           (frd_to_flu, False)):
        out = convert(v)
        where = [1, 0, 2][axis] if swaps else axis
        assert [not np.isfinite(x) for x in out] == [i == where for i in range(3)]
