"""VehicleHistory: the vehicle's state at a frame's capture time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_core.estimation.vehicle_history import ClockMap, VehicleHistory
from fan_core.geometry import euler_to_quat, quat_multiply, quat_to_euler
from fan_core.types import VehicleState


def _state(t: float, x: float = 0.0, vx: float = 0.0, pitch: float = 0.0) -> VehicleState:
    return VehicleState(t, np.array([x, 0.0, 4.0]), np.array([vx, 0.0, 0.0]),
                        euler_to_quat(0.0, pitch, 0.3))


def test_empty_history_has_no_state() -> None:
    assert VehicleHistory().at(1.0) is None


@pytest.mark.parametrize("t,x,pitch", [(0.0, 0.0, 0.0), (0.025, 0.25, 0.05),
                                       (0.05, 0.5, 0.1), (0.075, 0.75, 0.15)])
def test_between_samples_position_and_attitude_are_interpolated(t, x, pitch) -> None:
    h = VehicleHistory()
    for k in range(3):  # 1 m/s of travel per 0.1 s, pitching 0.1 rad per 0.05 s
        h.add(_state(0.05 * k, x=0.5 * k, vx=10.0, pitch=0.1 * k))
    s = h.at(t)
    assert s is not None and s.timestamp == pytest.approx(t)
    assert s.position[0] == pytest.approx(x, abs=1e-9)
    roll, p, yaw = quat_to_euler(s.quaternion)
    assert (roll, p, yaw) == pytest.approx((0.0, pitch, 0.3), abs=1e-9)


def test_after_the_newest_sample_it_extrapolates_at_the_last_rates_bounded() -> None:
    h = VehicleHistory(max_extrapolation_s=0.1)
    h.add(_state(0.0, x=0.0, vx=1.0, pitch=0.0))
    h.add(_state(0.05, x=0.05, vx=1.0, pitch=0.05))  # 1 rad/s of pitch
    s = h.at(0.08)
    assert s is not None and s.position[0] == pytest.approx(0.08, abs=1e-9)
    assert quat_to_euler(s.quaternion)[1] == pytest.approx(0.08, abs=1e-6)
    far = h.at(5.0)  # at most 0.1 s beyond the newest sample
    assert far is not None and far.timestamp == pytest.approx(0.15)
    assert far.position[0] == pytest.approx(0.15, abs=1e-9)
    assert quat_to_euler(far.quaternion)[1] == pytest.approx(0.15, abs=1e-6)


def test_before_the_oldest_sample_it_is_the_oldest_and_old_samples_go() -> None:
    h = VehicleHistory(span_s=0.5)
    for k in range(100):
        h.add(_state(0.01 * k, x=0.01 * k))
    assert len(h) <= 53
    s = h.at(0.0)
    assert s is not None and s.position[0] == pytest.approx(0.48, abs=0.011)


def test_a_sample_read_twice_is_kept_once() -> None:
    h = VehicleHistory()
    h.add(_state(0.1, x=1.0))
    h.add(_state(0.1, x=2.0))
    h.add(_state(0.05, x=3.0))
    assert len(h) == 1 and h.at(0.1).position[0] == 1.0


def test_interpolation_takes_the_short_way_round() -> None:
    """q and -q are the same attitude: the slerp must not swing through 2 pi."""
    h = VehicleHistory()
    a, b = _state(0.0, pitch=0.1), _state(0.1, pitch=0.2)
    b = VehicleState(b.timestamp, b.position, b.velocity, -b.quaternion)
    h.add(a)
    h.add(b)
    mid = h.at(0.05)
    assert mid is not None
    turn = quat_multiply(np.array([mid.quaternion[0], *-mid.quaternion[1:]]), a.quaternion)
    assert 2 * math.acos(min(abs(turn[0]), 1.0)) == pytest.approx(0.05, abs=1e-6)


@pytest.mark.parametrize("offset,ages,expected", [
    (0.0, [0.0, 0.02, 0.01], 0.0),      # one clock (simulation), telemetry a little old
    (0.0, [0.3, 0.1], 0.0),             # a lag under same_within_s is not a clock
    (4.1, [0.02, 0.0, 0.01], 4.1),      # PX4's boot time: the freshest state's gap
    (-1234.5, [0.05, 0.01], -1234.51),  # a camera's own clock, far ahead of the vehicle's
])
def test_clock_map_puts_frames_on_the_vehicle_clock(offset, ages, expected) -> None:
    clock = ClockMap()
    for k, age in enumerate(ages):
        t = 10.0 + k / 30
        clock.observe(t, t + offset - age)
    assert clock.offset_s == pytest.approx(expected, abs=1e-9)
    assert clock.to_vehicle(20.0) == pytest.approx(20.0 + expected, abs=1e-9)


def test_clock_map_forgets_old_gaps() -> None:
    clock = ClockMap(window=3)
    for k in range(3):
        clock.observe(float(k), k + 5.0)
    for k in range(3, 6):
        clock.observe(float(k), k + 2.0)  # the vehicle rebooted: its clock jumped back
    assert clock.offset_s == pytest.approx(2.0)
