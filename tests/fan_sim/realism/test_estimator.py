"""The estimated pose: sampled at its rate, late by its lag, off by drift and noise of
the set magnitudes; commands pass through, the truth is untouched."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_core.geometry import quat_multiply
from fan_core.types import FlightMode, VehicleState, VelocityCommand, quat_to_matrix
from fan_sim.realism.config import EstimatorSection
from fan_sim.realism.estimator import EstimatedPose
from fan_sim.realism.latency import DelayedCommands, PerceptionLatency, PerceptionTimer
from fan_sim.realism.processes import rotation_vector_quat
from fan_sim.realism.timeline import Timeline

from .conftest import FakeWorld, RecordingVehicle


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _setup(**fields: object) -> tuple[FakeWorld, Timeline, RecordingVehicle, EstimatedPose]:
    world = FakeWorld()
    timeline = Timeline(world)  # type: ignore[arg-type]
    truth = VehicleState(0.0, np.array([1.0, -2.0, 4.0]), np.array([0.5, 0.0, 0.0]),
                         _yaw_quat(0.7), FlightMode.VELOCITY)
    inner = RecordingVehicle(world, truth)
    return world, timeline, inner, EstimatedPose(inner, timeline, EstimatorSection(**fields),
                                                 np.random.default_rng(11))


def _errors(estimate: VehicleState, truth: VehicleState) -> tuple[np.ndarray, np.ndarray]:
    """Position error (m) and the attitude error as body-frame angles (rad)."""
    r_err = quat_to_matrix(truth.quaternion).T @ quat_to_matrix(estimate.quaternion)
    angles = np.array([r_err[2, 1] - r_err[1, 2], r_err[0, 2] - r_err[2, 0],
                       r_err[1, 0] - r_err[0, 1]]) / 2
    return estimate.position - truth.position, angles


def test_error_statistics() -> None:
    """Over 160 s at 50 Hz (one read per sample): each position axis has std
    sqrt(drift^2 + noise^2), roll / pitch / yaw sqrt(drift^2 + noise^2) in degrees, the
    velocity its white noise; the drift is slow (correlated over tau), the noise is not."""
    world, timeline, inner, vehicle = _setup(
        position_drift_m=0.3, altitude_drift_m=0.2, drift_tau_s=0.2, position_noise_m=0.05,
        velocity_noise_mps=0.1, attitude_drift_deg=0.8, yaw_drift_deg=2.0,
        attitude_tau_s=0.2, attitude_noise_deg=0.2)
    pos, att, vel = [], [], []
    for n in range(1, 8000):
        timeline.advance(n / 50.0)
        estimate, truth = vehicle.state(), inner.state()
        p, a = _errors(estimate, truth)
        pos.append(p)
        att.append(a)
        vel.append(estimate.velocity - truth.velocity)
    pos_e, att_e, vel_e = np.array(pos), np.degrees(np.array(att)), np.array(vel)
    assert pos_e.std(axis=0) == pytest.approx([math.hypot(0.3, 0.05)] * 2 + [
        math.hypot(0.2, 0.05)], rel=0.15)
    assert att_e.std(axis=0) == pytest.approx([math.hypot(0.8, 0.2)] * 2 + [
        math.hypot(2.0, 0.2)], rel=0.15)
    assert vel_e.std(axis=0) == pytest.approx([0.1] * 3, rel=0.05)
    # Drift: one tau apart the error still correlates e^-1 x (drift share of variance).
    lag = 10  # samples in tau = 0.2 s
    corr = np.corrcoef(pos_e[:-lag, 0], pos_e[lag:, 0])[0, 1]
    drift_share = 0.3 ** 2 / (0.3 ** 2 + 0.05 ** 2)
    assert corr == pytest.approx(math.exp(-1) * drift_share, abs=0.08)
    assert abs(np.corrcoef(vel_e[:-1, 0], vel_e[1:, 0])[0, 1]) < 0.03


@pytest.mark.parametrize("rate,lag", [(50.0, 0.0), (50.0, 0.02), (20.0, 0.15)])
def test_samples_are_held_and_late(rate: float, lag: float) -> None:
    """The follower reads the newest sample at least `lag` old: its age is in
    [lag, lag + 1 / rate)."""
    world, timeline, inner, vehicle = _setup(rate_hz=rate, lag_s=lag)
    ages = []
    for t in np.arange(0.5, 5.0, 0.0123):
        timeline.advance(float(t))
        ages.append(world.time - vehicle.state().timestamp)
    assert min(ages) >= lag - 1e-9
    assert max(ages) < lag + 1.0 / rate + world.physics_dt
    assert max(ages) > lag + 0.5 / rate  # it is held, not fresh each time


@pytest.mark.parametrize("read_hz", [30.0, 2.0])
def test_the_telemetry_between_reads_is_kept(read_hz: float) -> None:
    """`states_since` hands over every sample delivered since the last read (at least
    `lag_s` old, none from the future), once: a follower reading at 30 Hz, or at a slow
    detector's 2 Hz, gets the 50 Hz stream whole."""
    world, timeline, _, vehicle = _setup(rate_hz=50.0, lag_s=0.02)
    seen: list[float] = []
    newest = -math.inf
    for n in range(1, int(4 * read_hz)):
        timeline.advance(n / read_hz)
        got = vehicle.states_since(newest)
        assert all(world.time - s.timestamp >= 0.02 - 1e-9 for s in got)
        seen += [s.timestamp for s in got]
        newest = vehicle.state().timestamp
        assert not got or got[-1].timestamp == newest
    stamps = np.array(seen)
    assert np.diff(stamps) == pytest.approx(0.02, abs=world.physics_dt + 1e-9)
    assert stamps[-1] == pytest.approx(newest)
    # The follower's vehicle under a latency model passes the stream on.
    delayed = DelayedCommands(vehicle, timeline, PerceptionTimer(PerceptionLatency(0.0)))
    assert [s.timestamp for s in delayed.states_since(1.0)] == \
        [s.timestamp for s in vehicle.states_since(1.0)] != []


def test_without_errors_the_estimate_is_the_truth_and_commands_pass() -> None:
    world, timeline, inner, vehicle = _setup(rate_hz=1000.0)
    timeline.advance(1.0)
    estimate, truth = vehicle.state(), inner.state()
    assert np.array_equal(estimate.position, truth.position)
    assert np.allclose(estimate.quaternion, truth.quaternion, atol=1e-15)
    assert estimate.mode is FlightMode.VELOCITY
    command = VelocityCommand(1.0, np.array([0.3, 0.0, 0.0]))
    vehicle.send_velocity(command)
    vehicle.land()
    assert inner.commands == [(1.0, command)] and inner.requests == [(1.0, "land")]


def test_small_rotations() -> None:
    q = rotation_vector_quat(np.array([0.0, 0.0, 0.3]))
    assert q == pytest.approx(_yaw_quat(0.3))
    assert quat_multiply(_yaw_quat(0.2), _yaw_quat(0.3)) == pytest.approx(_yaw_quat(0.5))
