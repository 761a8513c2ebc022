"""fan_core.geometry against an independent reference: scipy's Rotation (MuJoCo's mju_*
in tests/fan_sim/test_geometry_mujoco.py).

Property tests over random unit quaternions and Euler angles (Hypothesis), plus the
edge cases where naive formulas fail: half turns (trace -1, w = 0) and gimbal lock.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fan_core import geometry as g
from fan_testing.strategies import quaternions

TOL = 1e-9
angle = st.floats(-4.0 * math.pi, 4.0 * math.pi, allow_nan=False)
vector = st.tuples(*(st.floats(-100.0, 100.0, allow_nan=False),) * 3).map(np.array)
fast = settings(max_examples=150, deadline=None)


def scipy_rot(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(q, scalar_first=True)


def same_rotation(a: np.ndarray, b: np.ndarray) -> bool:
    """q and -q are the same rotation."""
    return bool(np.allclose(a, b, atol=TOL) or np.allclose(a, -b, atol=TOL))


# Half turns and the identity: trace -1 and w = 0 exercise every branch of Shepperd's.
EDGE_QUATS = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
    [0.0, 1 / math.sqrt(2), 1 / math.sqrt(2), 0.0],
    [0.0, 0.0, 1 / math.sqrt(2), -1 / math.sqrt(2)],
    [1e-12, 0.0, 0.0, 1.0],
    [-1.0, 0.0, 0.0, 0.0],
]


@fast
@given(quaternions())
def test_matrix_matches_scipy_and_is_a_rotation(q: np.ndarray) -> None:
    r = g.quat_to_matrix(q)
    assert np.allclose(r, scipy_rot(q).as_matrix(), atol=TOL)
    assert np.allclose(r @ r.T, np.eye(3), atol=TOL)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=TOL)


@fast
@given(quaternions())
def test_matrix_to_quat_round_trip_is_canonical(q: np.ndarray) -> None:
    back = g.matrix_to_quat(g.quat_to_matrix(q))
    assert np.all(np.isfinite(back))
    assert back[0] >= 0.0
    assert np.linalg.norm(back) == pytest.approx(1.0, abs=TOL)
    assert same_rotation(back, q)
    assert same_rotation(back, scipy_rot(q).as_quat(canonical=True, scalar_first=True))


@pytest.mark.parametrize("q", EDGE_QUATS)
def test_half_turns_and_identity(q: list[float]) -> None:
    quat = np.array(q) / np.linalg.norm(q)
    back = g.matrix_to_quat(g.quat_to_matrix(quat))
    assert np.all(np.isfinite(back)) and back[0] >= 0.0
    assert same_rotation(back, quat)
    assert np.allclose(g.quat_to_matrix(back), scipy_rot(quat).as_matrix(), atol=TOL)
    assert g.quat_canonical(quat)[0] >= 0.0
    assert same_rotation(g.quat_canonical(quat), quat)


@fast
@given(quaternions(), quaternions(), vector)
def test_composition_and_rotation_of_vectors(a: np.ndarray, b: np.ndarray,
                                             v: np.ndarray) -> None:
    ab = g.quat_multiply(a, b)
    assert np.allclose(g.quat_to_matrix(ab), g.quat_to_matrix(a) @ g.quat_to_matrix(b),
                       atol=TOL)
    assert same_rotation(ab, (scipy_rot(a) * scipy_rot(b)).as_quat(scalar_first=True))
    assert np.allclose(g.rotate(a, v), scipy_rot(a).apply(v), atol=1e-7)
    ident = g.quat_multiply(a, g.quat_conjugate(a))
    assert same_rotation(ident, np.array([1.0, 0.0, 0.0, 0.0]))
    assert np.allclose(g.rotate(a, np.stack([v, 2 * v])), [scipy_rot(a).apply(v),
                                                           scipy_rot(a).apply(2 * v)], atol=1e-7)


@pytest.mark.filterwarnings("ignore:Gimbal lock detected")
@fast
@given(quaternions())
def test_yaw_and_euler_match_scipy(q: np.ndarray) -> None:
    yaw_ref, pitch_ref, roll_ref = scipy_rot(q).as_euler("ZYX")
    roll, pitch, yaw = g.quat_to_euler(q)
    assert all(math.isfinite(a) for a in (roll, pitch, yaw))
    assert pitch == pytest.approx(pitch_ref, abs=1e-6)
    if abs(math.cos(pitch_ref)) > 1e-3:  # yaw and roll are defined away from gimbal lock
        assert g.wrap_pi(yaw - yaw_ref) == pytest.approx(0.0, abs=1e-6)
        assert g.wrap_pi(roll - roll_ref) == pytest.approx(0.0, abs=1e-6)
        assert g.wrap_pi(g.quat_to_yaw(q) - yaw_ref) == pytest.approx(0.0, abs=1e-6)


@fast
@given(angle, st.floats(-1.5, 1.5), angle)
def test_euler_to_quat_matches_scipy_and_round_trips(roll: float, pitch: float,
                                                     yaw: float) -> None:
    q = g.euler_to_quat(roll, pitch, yaw)
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=TOL)
    assert same_rotation(q, Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat(
        scalar_first=True))
    r2, p2, y2 = g.quat_to_euler(q)
    assert p2 == pytest.approx(pitch, abs=1e-7)
    assert g.wrap_pi(r2 - roll) == pytest.approx(0.0, abs=1e-7)
    assert g.wrap_pi(y2 - yaw) == pytest.approx(0.0, abs=1e-7)


def test_gimbal_lock_is_finite() -> None:
    for pitch in (math.pi / 2, -math.pi / 2):
        q = g.euler_to_quat(0.3, pitch, -0.4)
        q = q * (1 + 1e-15)  # rounding just past |sin(pitch)| = 1
        assert all(math.isfinite(a) for a in g.quat_to_euler(q))
        assert g.quat_to_euler(q)[1] == pytest.approx(pitch, abs=1e-6)


@fast
@given(angle)
def test_yaw_quat_and_wrap(yaw: float) -> None:
    q = g.yaw_to_quat(yaw)
    assert same_rotation(q, Rotation.from_euler("z", yaw).as_quat(scalar_first=True))
    assert g.wrap_pi(g.quat_to_yaw(q) - yaw) == pytest.approx(0.0, abs=1e-9)
    w = g.wrap_pi(yaw)
    assert -math.pi <= w < math.pi
    assert math.sin(w) == pytest.approx(math.sin(yaw), abs=1e-9)
    assert math.cos(w) == pytest.approx(math.cos(yaw), abs=1e-9)


@fast
@given(quaternions(), vector)
def test_enu_flu_to_ned_frd_describes_the_same_body(q: np.ndarray, v_flu: np.ndarray) -> None:
    """A body vector mapped to the world is the same physical vector in either convention."""
    q_ned = g.quat_enu_flu_to_ned_frd(q)
    assert q_ned[0] >= 0.0
    world_enu = g.rotate(q, v_flu)
    world_ned = g.rotate(q_ned, g.flu_to_frd(v_flu))
    assert np.allclose(g.enu_to_ned(world_enu), world_ned, atol=1e-7)
    assert np.allclose(g.ned_to_enu(world_ned), world_enu, atol=1e-7)
    assert np.allclose(g.frd_to_flu(g.flu_to_frd(v_flu)), v_flu)
    assert same_rotation(g.quat_ned_frd_to_enu_flu(q_ned), q)
    # scipy: the axis changes as rotations (both are half turns).
    ned_from_enu = Rotation.from_matrix(g.ENU_FROM_NED).inv()
    flu_from_frd = Rotation.from_matrix(g.FLU_FROM_FRD)
    ref = (ned_from_enu * scipy_rot(q) * flu_from_frd).as_quat(scalar_first=True)
    assert same_rotation(q_ned, ref)


@fast
@given(angle)
def test_yaw_conventions(yaw_enu: float) -> None:
    """A level body's NED heading is yaw_enu_to_ned of its ENU heading, and back."""
    q_ned = g.quat_enu_flu_to_ned_frd(g.yaw_to_quat(yaw_enu))
    yaw_ned = g.yaw_enu_to_ned(yaw_enu)
    assert g.wrap_pi(g.quat_to_yaw(q_ned) - yaw_ned) == pytest.approx(0.0, abs=1e-7)
    assert g.wrap_pi(g.yaw_ned_to_enu(yaw_ned) - yaw_enu) == pytest.approx(0.0, abs=1e-9)
