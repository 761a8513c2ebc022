"""The target estimator: Singer's model against its closed form, consistency on noisy
tracks, fast stops and turns, prediction through an occlusion and out of it, the speed
bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from fan_core.estimation import target_filter
from fan_core.estimation.target_filter import (
    FilterParams,
    GroundMeasurement,
    TargetFilter,
    singer_matrices,
)

SIGMA = 0.02  # m, measurement noise of the tests (a mask centroid at 4 m)
RATE = 30.0


def _van_loan(dt: float, accel_std: float, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """F and Q of one axis by Van Loan's matrix exponential: an independent reference."""
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / tau]])
    g = np.array([[0.0], [0.0], [1.0]])
    m = np.zeros((6, 6))
    m[:3, :3], m[:3, 3:], m[3:, 3:] = -a, g @ g.T * (2 * accel_std ** 2 / tau), a.T
    e = expm(m * dt)
    f = e[3:, 3:].T
    return f, f @ e[:3, 3:]


@pytest.mark.parametrize("dt,accel_std,tau", [
    (1 / 30, 2.0, 0.5), (0.1, 2.0, 0.5), (1.0, 0.5, 0.5), (0.01, 3.0, 2.0), (2e-4, 2.0, 0.5),
    (0.24, 2.0, 0.5), (0.26, 2.0, 0.5), (3.0, 2.0, 0.5),
])
def test_singer_matrices_match_the_matrix_exponential(dt, accel_std, tau):
    f, q = singer_matrices(dt, accel_std, tau)
    f_ref, q_ref = _van_loan(dt, accel_std, tau)
    for axis in (0, 1):
        idx = [axis, axis + 2, axis + 4]
        np.testing.assert_allclose(f[np.ix_(idx, idx)], f_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(q[np.ix_(idx, idx)], q_ref, rtol=1e-6, atol=1e-18)
    assert np.allclose(q[np.ix_([0, 2, 4], [1, 3, 5])], 0.0)  # axes independent


def _track(path, t0: float, t1: float, seed: int = 0, params: FilterParams | None = None):
    """Filter a path p(t) sampled at RATE with SIGMA noise; returns (times, truth,
    estimates, squared Mahalanobis distances of the innovations)."""
    rng = np.random.default_rng(seed)
    f = TargetFilter(params)
    ts = np.arange(t0, t1, 1.0 / RATE)
    truth, est, d2 = [], [], []
    for t in ts:
        p = np.asarray(path(t), dtype=float)
        m = GroundMeasurement(float(t), p + rng.normal(0.0, SIGMA, 2), SIGMA ** 2 * np.eye(2))
        if not f.initialized:
            f.initialize(m)
        else:
            d2.append(f.update(m))
        truth.append(p)
        est.append(f.estimate())
    return ts, np.array(truth), est, np.array(d2)


def test_constant_velocity_is_learnt_and_the_gate_is_consistent():
    ts, truth, est, d2 = _track(lambda t: (1.5 * t, 0.3 - 0.5 * t), 0.0, 10.0)
    late = [e for t, e in zip(ts, est, strict=True) if t > 3.0]
    v = np.array([e.velocity for e in late])
    # Singer's manoeuvre noise (2 m/s^2) keeps the velocity lively: 0.1-0.2 m/s of noise
    # at 2 cm, 30 Hz (benchmarks/bench_target_filter.py compares the models).
    assert np.abs(v - [1.5, -0.5]).max() < 0.5
    assert np.sqrt(np.mean(np.sum((v - [1.5, -0.5]) ** 2, axis=1))) < 0.2
    # Innovations are chi-square with 2 dof: about 0.3% beyond 3.4 sigma, none near 5.
    assert np.mean(d2 > 3.4 ** 2) < 0.01
    assert d2.max() < 25.0


def test_a_hard_stop_is_followed_within_half_a_second():
    """3 m/s braking at 6 m/s^2 to a standstill (a stop-and-go car)."""
    def path(t):
        if t < 2.0:
            return (3.0 * t, 0.0)
        s = min(t - 2.0, 0.5)
        return (6.0 + 3.0 * s - 3.0 * s * s, 0.0)

    ts, truth, est, d2 = _track(path, 0.0, 4.0)
    after = [e for t, e in zip(ts, est, strict=True) if t > 3.0]  # 0.5 s after the stop
    assert max(abs(e.velocity[0]) for e in after) < 0.45
    assert np.mean([abs(e.velocity[0]) for e in after]) < 0.2
    assert max(abs(e.position[0] - 6.75) for e in after) < 0.05
    # The manoeuvre never looks like a jump to the 4-sigma gate.
    assert d2.max() < 4.0 ** 2


def test_a_tight_turn_is_tracked_with_a_small_lag():
    """3 m/s on a 1.5 m radius circle: 6 m/s^2 of centripetal acceleration."""
    r, w = 1.5, 2.0

    def path(t):
        return (r * math.cos(w * t), r * math.sin(w * t))

    ts, truth, est, d2 = _track(path, 0.0, 6.0)
    late = [(t, e) for t, e in zip(ts, est, strict=True) if t > 2.0]
    v_err = [np.linalg.norm(e.velocity - r * w * np.array([-math.sin(w * t), math.cos(w * t)]))
             for t, e in late]
    assert np.mean(v_err) < 0.35  # of 3 m/s
    assert np.mean(d2 > 4.0 ** 2) < 0.01 and d2.max() < 5.0 ** 2


def test_hidden_target_is_predicted_straight_on_with_a_slowly_widening_gate():
    ts, truth, est, _ = _track(lambda t: (1.2 * t, 0.0), 0.0, 3.0)
    f_hidden = TargetFilter()
    f_seen = TargetFilter()
    rng = np.random.default_rng(1)
    for t in ts:
        m = GroundMeasurement(float(t), np.array([1.2 * t, 0.0]) + rng.normal(0, SIGMA, 2),
                              SIGMA ** 2 * np.eye(2))
        for f in (f_hidden, f_seen):
            f.initialize(m) if not f.initialized else f.update(m)
    f_hidden.hide()
    assert f_hidden.hidden and not f_seen.hidden
    t_end = float(ts[-1]) + 1.5  # 1.5 s in the tunnel
    hidden, seen = f_hidden.peek(t_end), f_seen.peek(t_end)
    assert abs(hidden.position[0] - 1.2 * t_end) < 0.1
    assert abs(hidden.position[1]) < 0.1
    # The hidden target's manoeuvres are assumed small: a tighter gate than the seen one's.
    assert hidden.position_std_m < 0.6 * seen.position_std_m
    assert 0.05 < hidden.position_std_m < 0.5
    # The next update ends the hidden prediction.
    f_hidden.update(GroundMeasurement(t_end, np.array([1.2 * t_end, 0.0]),
                                      SIGMA ** 2 * np.eye(2)))
    assert not f_hidden.hidden


def test_velocity_uncertainty_is_bounded_by_the_top_speed():
    f = TargetFilter(FilterParams(max_speed_mps=2.0))
    f.initialize(GroundMeasurement(0.0, np.zeros(2), SIGMA ** 2 * np.eye(2)))
    for t in (1.0, 5.0, 30.0):
        est = f.peek(t)
        assert np.diag(est.velocity_covariance).max() <= 4.0 + 1e-9
        assert np.all(np.linalg.eigvalsh(est.covariance) > -1e-9)  # still a covariance
    # Position then widens at about the top speed at most.
    assert f.peek(30.0).position_std_m < 2.0 * 30.0


def test_gate_is_the_squared_mahalanobis_distance():
    f = TargetFilter()
    f.initialize(GroundMeasurement(0.0, np.zeros(2), 0.01 * np.eye(2)))
    p = f.estimate().position_covariance
    sd = math.sqrt(p[0, 0] + 0.01)
    m = GroundMeasurement(0.0, np.array([5.0 * sd, 0.0]), 0.01 * np.eye(2))
    assert f.gate(m) == pytest.approx(25.0, rel=1e-6)


def test_copy_is_independent_and_use_before_a_track_is_an_error():
    f = TargetFilter()
    with pytest.raises(RuntimeError, match="initialize"):
        f.predict(1.0)
    f.initialize(GroundMeasurement(0.0, np.zeros(2), 0.01 * np.eye(2)))
    g = f.copy()
    f.update(GroundMeasurement(0.1, np.array([1.0, 0.0]), 0.01 * np.eye(2)))
    assert g.estimate().position[0] == 0.0 and f.estimate().position[0] > 0.5
    with pytest.raises(ValueError, match="accel_time_s"):
        TargetFilter(FilterParams(accel_time_s=0.0))


def test_a_hidden_target_is_predicted_on_at_the_velocity_the_caller_gives():
    """`hide(velocity)`: the follower's steadier velocity replaces a swing of the estimate."""
    f = TargetFilter()
    f.initialize(GroundMeasurement(0.0, np.zeros(2), SIGMA ** 2 * np.eye(2)),
                 velocity=np.array([0.04, 0.25]))
    f.hide(np.array([1.2, 0.0]))
    np.testing.assert_allclose(f.peek(2.0).position, [2.4, 0.0], atol=1e-9)
    np.testing.assert_allclose(f.peek(2.0).velocity, [1.2, 0.0], atol=1e-9)


def test_the_manoeuvre_factor_scales_the_acceleration_until_a_new_track_or_a_hide():
    """A factor k on the acceleration: the prediction widens as under accel_std k times as
    large; copies keep it, a new track and a hidden target go back to the model's own."""
    f = TargetFilter()
    f.initialize(GroundMeasurement(0.0, np.zeros(2), SIGMA ** 2 * np.eye(2)),
                 velocity_std_mps=0.01)
    plain = f.peek(0.2).position_std_m
    f.manoeuvre = 3.0
    wide = f.peek(0.2).position_std_m
    g = TargetFilter(FilterParams(accel_std_mps2=6.0))
    g.initialize(GroundMeasurement(0.0, np.zeros(2), SIGMA ** 2 * np.eye(2)),
                 velocity_std_mps=0.01)
    g._p[4:, 4:] = f._p[4:, 4:]  # the same start: only the manoeuvres differ
    assert wide == pytest.approx(g.peek(0.2).position_std_m, rel=1e-9)
    assert wide > 1.3 * plain
    assert f.copy().manoeuvre == 3.0
    f.hide()
    assert f.manoeuvre == 1.0
    f.manoeuvre = 2.0
    f.initialize(GroundMeasurement(1.0, np.zeros(2), SIGMA ** 2 * np.eye(2)))
    assert f.manoeuvre == 1.0
    with pytest.raises(ValueError, match="must be >= 1"):
        f.manoeuvre = 0.5


def _turn_under_cover(t: float) -> tuple[np.ndarray, np.ndarray]:
    """East at 2 m/s, a right-hand quarter circle of 1 m from 2.2 s, then south: (position,
    velocity)."""
    arc_s = math.pi / 2.0 / 2.0
    if t < 2.2:
        return np.array([2.0 * t, 0.0]), np.array([2.0, 0.0])
    if t < 2.2 + arc_s:
        a = 2.0 * (t - 2.2)
        return (np.array([4.4 + math.sin(a), math.cos(a) - 1.0]),
                2.0 * np.array([math.cos(a), -math.sin(a)]))
    return np.array([5.4, -1.0 - 2.0 * (t - 2.2 - arc_s)]), np.array([0.0, -2.0])


def _straight(t: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([2.0 * t, 0.0]), np.array([2.0, 0.0])


def _out_from_cover(path, n_after: int, monkeypatch: pytest.MonkeyPatch | None = None):
    """Seen at RATE until 2 s, hidden until 3.1 s, then `n_after` reports: (estimate,
    true velocity). With `monkeypatch`, the hidden prediction's covariance is kept
    whatever the report (the filter before the emergence rule)."""
    if monkeypatch is not None:
        monkeypatch.setattr(target_filter, "_EMERGED_OFF_D2", math.inf)
    rng = np.random.default_rng(0)
    f = TargetFilter()
    for t in np.arange(0.0, 2.0, 1.0 / RATE):
        m = GroundMeasurement(float(t), path(t)[0] + rng.normal(0.0, SIGMA, 2),
                              SIGMA ** 2 * np.eye(2))
        f.initialize(m) if not f.initialized else f.update(m)
    f.hide()
    for k in range(n_after):
        t = 3.1 + k / RATE
        f.update(GroundMeasurement(t, path(t)[0] + rng.normal(0.0, SIGMA, 2),
                                   SIGMA ** 2 * np.eye(2)))
    return f.estimate(), path(t)[1]


@pytest.mark.parametrize("n_after", [1, 3])
def test_a_target_that_turned_unseen_gets_its_new_velocity_sooner(
        monkeypatch: pytest.MonkeyPatch, n_after: int):
    """Out of a 1.1 s cover heading south after a turn it was predicted straight through:
    the reports off the straight-on prediction take the manoeuvre model's uncertainty over
    the hidden time, and the velocity follows them (measured: 0.60 / 0.40 m/s off after 1
    / 3 reports, against 0.94 / 0.62 with the hidden prediction's covariance)."""
    est, truth = _out_from_cover(_turn_under_cover, n_after)
    error = float(np.linalg.norm(est.velocity - truth))
    kept, _ = _out_from_cover(_turn_under_cover, n_after, monkeypatch)
    error_kept = float(np.linalg.norm(kept.velocity - truth))
    assert error <= 0.65
    assert error_kept - error >= 0.2


def test_a_target_that_drove_straight_on_keeps_the_hidden_prediction(
        monkeypatch: pytest.MonkeyPatch):
    """Out where it was predicted, the report leaves the estimate as the hidden
    prediction's covariance has it: the same as without the emergence rule."""
    est, truth = _out_from_cover(_straight, 6)
    kept, _ = _out_from_cover(_straight, 6, monkeypatch)
    np.testing.assert_array_equal(est.velocity, kept.velocity)
    np.testing.assert_array_equal(est.covariance, kept.covariance)
    assert float(np.linalg.norm(est.velocity - truth)) < 0.25


def test_peek_unseen_widens_a_hidden_prediction_to_the_models_own_manoeuvres():
    """Hidden 1.5 s: where the target can be if it did not drive straight on is the
    manoeuvre model's spread (over a metre), not the hidden prediction's; the mean is the
    same. Seen, the two agree."""
    f = TargetFilter()
    for k in range(60):
        t = k / RATE
        m = GroundMeasurement(t, np.array([2.0 * t, 0.0]), SIGMA ** 2 * np.eye(2))
        f.initialize(m) if not f.initialized else f.update(m)
    t_seen = 59 / RATE
    np.testing.assert_array_equal(f.peek_unseen(t_seen + 0.5).covariance,
                                  f.peek(t_seen + 0.5).covariance)
    f.hide()
    hidden, unseen = f.peek(t_seen + 1.5), f.peek_unseen(t_seen + 1.5)
    np.testing.assert_array_equal(unseen.position, hidden.position)
    assert hidden.position_std_m < 0.5
    assert unseen.position_std_m > 2.0 * hidden.position_std_m
    assert unseen.position_std_m > 1.0
    assert f.hidden  # peeking changes nothing


@pytest.mark.parametrize("yaw_deg", [0.0, 37.0, -120.0])
def test_constrained_across_a_tunnels_axis_the_hidden_prediction_stays_on_it(yaw_deg):
    """Hidden at 1.2 m/s with its heading 6.5 deg off a tunnel's axis (0.14 m/s across),
    seen last 0.15 m beside the roof's centre line: told the axis, 10 s on it lies where it
    went in across the axis to within 3 cm (its report is better than the roof's spread),
    where straight on it would be 1.4 m off; along the axis it keeps its speed."""
    a = math.radians(yaw_deg)
    axis, normal = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    centre = np.array([2.0, -1.0])
    f = TargetFilter()
    f.initialize(GroundMeasurement(0.0, centre - 0.15 * normal, SIGMA ** 2 * np.eye(2)),
                 velocity=1.23 * axis - 0.14 * normal, velocity_std_mps=0.1)
    f.hide()
    free = f.copy()
    f.constrain_across(centre + 5.0 * axis, axis, 0.2, 0.01)
    later, drifted = f.peek(10.0), free.peek(10.0)
    went_in = centre - 0.15 * normal
    assert abs(float(normal @ (drifted.position - went_in))) > 1.35
    assert abs(float(normal @ (later.position - went_in))) < 0.03
    assert abs(float(normal @ later.velocity)) < 0.005
    assert float(axis @ later.velocity) == pytest.approx(1.23, abs=0.02)
    assert np.all(np.linalg.eigvalsh(f.estimate().covariance) > -1e-12)
    assert f.hidden


@pytest.mark.parametrize("yaw_deg", [0.0, 37.0, -120.0])
def test_held_at_a_covers_edge_the_hidden_prediction_waits_there(yaw_deg):
    """Hidden at 1.7 m/s and predicted 0.7 m past the point it was not seen beyond (a
    tunnel's exit): held there, its position along the motion is that point's and it is
    at rest along it, with the spreads given, the acceleration along it zero; across the
    motion the estimate is kept. 4 s on it still waits at the point (within 1 cm)."""
    a = math.radians(yaw_deg)
    axis, normal = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    f = TargetFilter()
    f.initialize(GroundMeasurement(0.0, np.zeros(2), SIGMA ** 2 * np.eye(2)),
                 velocity=1.7 * axis, velocity_std_mps=0.1)
    f.hide()
    before = f.predict(2.0)
    edge = before.position - 0.7 * axis + 0.2 * normal  # across, the point is ignored
    f.hold(edge, before.velocity, 0.3, 0.85)
    held = f.estimate()
    assert float(axis @ held.position) == pytest.approx(float(axis @ edge), abs=1e-6)
    assert float(normal @ held.position) == pytest.approx(float(normal @ before.position),
                                                          abs=1e-9)
    assert abs(float(axis @ held.velocity)) < 1e-6
    assert abs(float(axis @ held.acceleration)) < 1e-6
    along = held.covariance[np.ix_([0, 1], [0, 1])]
    assert math.sqrt(float(axis @ along @ axis)) == pytest.approx(0.3, rel=1e-3)
    velocity = held.covariance[np.ix_([2, 3], [2, 3])]
    assert math.sqrt(float(axis @ velocity @ axis)) == pytest.approx(0.85, rel=1e-3)
    assert np.all(np.linalg.eigvalsh(held.covariance) > -1e-12)
    later = f.peek(6.0)
    assert abs(float(axis @ (later.position - edge))) < 0.01
    assert f.hidden
