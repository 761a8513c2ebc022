"""Target motion: paths follow their speed profile and loop; bursts push then rest."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_sim.scenario import BurstsMotion, PathMotion
from fan_sim.targets.motion import BurstsTrajectory, PathTrajectory, SpeedProfile

SQUARE = [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (0.0, 4.0)]


def path(**kw: object) -> PathTrajectory:
    return PathTrajectory(PathMotion(type="path", waypoints=SQUARE, **kw))  # type: ignore[arg-type]


def speeds(traj: PathTrajectory, t: np.ndarray) -> np.ndarray:
    p = np.array([traj.pose(float(x))[:2] for x in t])
    return np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)


def test_closed_linear_path_is_the_polygon_at_constant_speed() -> None:
    traj = path(interpolation="linear", speed_mps=2.0, start_s=1.0, accel_mps2=4.0)
    assert traj.length == pytest.approx(16.0, rel=1e-6)
    assert traj.pose(0.5)[:2] == pytest.approx((0.0, 0.0))  # waits until start_s
    t = np.arange(2.0, 9.0, 0.01)
    assert np.allclose(speeds(traj, t), 2.0, atol=1e-6)
    # Ramp 0 -> 2 m/s at 4 m/s^2 takes 0.5 s and covers 0.5 m; one lap later it is back.
    t_lap = 1.5 + (16.0 - 0.5) / 2.0
    assert traj.pose(t_lap)[:2] == pytest.approx((0.0, 0.0), abs=1e-6)
    assert traj.pose(1.5 + 3.5 / 2.0)[:2] == pytest.approx((4.0, 0.0), abs=1e-6)
    # Heading follows the edge: east on the first, north on the second.
    assert traj.pose(2.0)[3] == pytest.approx(0.0, abs=1e-6)
    assert math.cos(traj.pose(1.5 + 5.5 / 2.0)[3] - math.pi / 2) == pytest.approx(1.0)


def test_spline_passes_every_waypoint_and_keeps_speed() -> None:
    traj = path(speed_mps=1.0)
    pts = traj.points()[:, :2]
    for w in SQUARE:
        assert np.min(np.linalg.norm(pts - np.array(w), axis=1)) < 0.01
    t = np.arange(0.0, 30.0, 0.02)
    assert np.allclose(speeds(traj, t)[60:], 1.0, atol=0.01)
    yaw = np.array([traj.pose(float(x))[3] for x in t])
    turn = (np.diff(yaw) + math.pi) % (2 * math.pi) - math.pi
    assert np.max(np.abs(turn)) < 0.1  # no heading jumps at corners or at the seam
    assert np.sum(turn) == pytest.approx(2 * math.pi * 30.0 / traj.length, rel=0.1)


def test_open_path_stops_at_the_end() -> None:
    traj = path(closed=False, interpolation="linear", speed_mps=1.0, accel_mps2=50.0)
    assert traj.pose(100.0)[:2] == pytest.approx((0.0, 4.0))
    assert traj.pose(200.0)[:2] == pytest.approx((0.0, 4.0))


def test_speed_profile_integrates_piecewise_linear_speed() -> None:
    profile = SpeedProfile([(2.0, 0.0), (4.0, 2.0), (6.0, 2.0), (7.0, 0.0)])
    assert profile.distance(1.0) == 0.0
    assert profile.distance(4.0) == pytest.approx(2.0)
    assert profile.distance(6.0) == pytest.approx(6.0)
    assert profile.distance(7.0) == pytest.approx(7.0)
    assert profile.distance(20.0) == pytest.approx(7.0)  # held at the last speed, 0


def test_heights_come_from_waypoints_or_height_m() -> None:
    traj = PathTrajectory(PathMotion(type="path", waypoints=SQUARE, height_m=1.5))
    assert traj.pose(3.0)[2] == pytest.approx(1.5)
    three_d = [(0.0, 0.0, 1.0), (4.0, 0.0, 2.0), (4.0, 4.0, 1.0)]
    traj = PathTrajectory(PathMotion(type="path", waypoints=three_d, interpolation="linear"))
    z = [traj.pose(float(t))[2] for t in np.arange(0, 12, 0.1)]
    assert min(z) == pytest.approx(1.0, abs=0.02) and max(z) == pytest.approx(2.0, abs=0.02)


def test_bursts_push_then_rest_inside_the_area() -> None:
    motion = BurstsMotion(type="bursts", start=(0.0, 0.0), area=(-1.0, -1.0, 1.0, 1.0),
                          first_s=2.0, pause_s=(1.0, 2.0), push_s=(0.5, 1.0),
                          distance_m=(0.5, 1.5))
    traj = BurstsTrajectory(motion, np.random.default_rng(3))
    t = np.arange(0.0, 60.0, 0.01)
    poses = np.array([traj.pose(float(x)) for x in t])
    assert np.all(np.abs(poses[:, :2]) <= 1.0 + 1e-9)
    assert np.all(poses[t < 2.0, :2] == 0.0)
    pushes = traj.pushes(60.0)
    assert 12 <= len(pushes) <= 40
    v = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1) / 0.01
    in_push = np.zeros(len(v), dtype=bool)
    for start, end in pushes:
        in_push |= (t[1:] > start) & (t[:-1] < end)
    assert np.all(v[~in_push] == 0.0)  # still between pushes
    assert np.median(v[in_push]) > 0.3  # moving during them
    # Evaluation order does not matter: a fresh trajectory asked backwards agrees.
    again = BurstsTrajectory(motion, np.random.default_rng(3))
    assert again.pose(59.0) == traj.pose(59.0) and again.pose(10.0) == traj.pose(10.0)
