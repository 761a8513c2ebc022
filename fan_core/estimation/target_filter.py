"""The target's ground position and velocity in the world frame: a Kalman filter.

State per horizontal axis: position, velocity, acceleration (x and y independent, 6 in
all). The motion model is Singer's: the acceleration is a first-order Markov process
with time constant `accel_time_s` and stationary standard deviation `accel_std_mps2`.
It tracks the acceleration of a turn or a brake (what a constant-velocity model lags
behind), while the acceleration it predicts fades within `accel_time_s`, so a
prediction over seconds (through a tunnel) does not run off quadratically.
benchmarks/bench_target_filter.py compares it with constant-velocity and
constant-acceleration models on fast, turning and stop-and-go tracks.

The measurement is the target's ground position (x, y) with a 2x2 covariance
(`GroundMeasurement`, from fan_core.estimation.measurement). `predict(t)` advances to a
time, `update(m)` fuses one measurement, `gate(m)` is the squared Mahalanobis distance
of a measurement from the prediction: what the identity and the search gates use.

Speed is bounded: the target cannot go faster than `max_speed_mps`, so the velocity
variance never grows beyond that speed's square (a long prediction then widens in
position at that speed at most, as a search should).

While the target is hidden (`hide`) it is predicted straight on under small manoeuvres.
A target that comes out off that prediction turned or braked unseen: the first update
after the cover then takes the uncertainty the full manoeuvre model would have grown
over the hidden time, so the reports that follow set its new velocity at once instead
of over a second (a car turning under a canopy at 2 m/s came out heading south while
its estimate still drove west; the vehicle overshot the corner and lost it).
`peek_unseen` is that uncertainty ahead of a report: where a hidden target can be if it
did not drive straight on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np

from fan_core.types import FloatArray

_POS, _VEL, _ACC = (0, 1), (2, 3), (4, 5)
_MAX_STEP_S = 0.1  # prediction step (frames are shorter; coasting and searching are not)
_MAX_STEPS = 50
_MATRIX_CACHE = 16  # step lengths whose transition matrices a filter keeps
# A report after a hidden stretch this far off the straight-on prediction (squared
# Mahalanobis, 2 dof) says the target manoeuvred unseen. Measured at emergence: cars
# that drove straight through tunnels of 1.5-8 m 0.01-0.57, a car that turned under a
# canopy at 2 m/s 2.1-3.0.
_EMERGED_OFF_D2 = 1.0


@dataclass(frozen=True)
class GroundMeasurement:
    """The target's position on the ground (world xy, m) at `timestamp`, and its 2x2
    covariance (m^2)."""

    timestamp: float
    position: FloatArray
    covariance: FloatArray


@dataclass(frozen=True)
class TargetEstimate:
    """The filter's state at `timestamp`: world xy position (m), velocity (m/s),
    acceleration (m/s^2) and the 6x6 covariance (order x, y, vx, vy, ax, ay)."""

    timestamp: float
    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    covariance: FloatArray

    @property
    def position_covariance(self) -> FloatArray:
        return self.covariance[:2, :2]

    @property
    def velocity_covariance(self) -> FloatArray:
        return self.covariance[2:4, 2:4]

    def gate(self, m: GroundMeasurement) -> float:
        """Squared Mahalanobis distance of `m` from this estimate's position (2 dof), the
        estimate taken at the measurement's time."""
        nu = m.position - self.position
        return float(nu @ np.linalg.solve(self.position_covariance + m.covariance, nu))

    @property
    def position_std_m(self) -> float:
        """The largest standard deviation of the position (m), along its worst axis."""
        return math.sqrt(max(float(np.linalg.eigvalsh(self.position_covariance)[-1]), 0.0))


@dataclass(frozen=True)
class FilterParams:
    """accel_std_mps2 / accel_time_s: Singer's manoeuvre model. hidden_accel_std_mps2:
    the manoeuvres assumed while the target is hidden (a car in a tunnel drives on).
    max_speed_mps: bound on the velocity's uncertainty. initial_speed_std_mps: velocity
    uncertainty of a new track (it starts at rest)."""

    accel_std_mps2: float = 2.0
    accel_time_s: float = 0.5
    hidden_accel_std_mps2: float = 0.5
    max_speed_mps: float = 5.0
    initial_speed_std_mps: float = 1.5


class TargetFilter:
    """Kalman filter of one target's ground motion (see the module docstring)."""

    def __init__(self, params: FilterParams | None = None) -> None:
        self.params = params or FilterParams()
        if self.params.accel_time_s <= 0 or self.params.accel_std_mps2 < 0:
            raise ValueError(f"TargetFilter: accel_time_s must be > 0 and accel_std_mps2 "
                             f">= 0, got {self.params}")
        self._x = np.zeros(6)
        self._p = np.eye(6)
        self._t = 0.0
        self._initialized = False
        self._hidden = False
        # (time, covariance) where `hide` began, the manoeuvres the model's own.
        self._hidden_from: tuple[float, FloatArray] | None = None
        self._manoeuvre = 1.0
        self._matrices: dict[tuple[float, float], tuple[FloatArray, FloatArray]] = {}

    @property
    def hidden(self) -> bool:
        """Predicting through an occlusion (since `hide()`, until the next update)."""
        return self._hidden

    @property
    def manoeuvre(self) -> float:
        """The factor on `accel_std_mps2` of the predictions from now on (1: the model's
        own): raised by a caller that sees a manoeuvre the model did not expect."""
        return self._manoeuvre

    @manoeuvre.setter
    def manoeuvre(self, factor: float) -> None:
        if not factor >= 1.0:
            raise ValueError(f"TargetFilter.manoeuvre: the factor must be >= 1, got {factor}")
        self._manoeuvre = float(factor)

    @property
    def initialized(self) -> bool:
        return self._initialized

    @property
    def timestamp(self) -> float:
        return self._t

    def copy(self) -> TargetFilter:
        """An independent copy of the filter and its state."""
        other = TargetFilter(self.params)
        other._x, other._p, other._t = self._x.copy(), self._p.copy(), self._t
        other._initialized, other._hidden = self._initialized, self._hidden
        other._manoeuvre = self._manoeuvre
        other._hidden_from = self._hidden_from  # never written to, only replaced
        other._matrices = self._matrices.copy()  # the matrices are never written to
        return other

    def reset(self) -> None:
        """Forget the target: the next measurement starts a new track."""
        self._initialized = False

    def initialize(self, m: GroundMeasurement, velocity: FloatArray | None = None,
                   velocity_std_mps: float | None = None) -> None:
        """Start a track at measurement `m`, at rest unless `velocity` is given."""
        p = self.params
        self._x = np.zeros(6)
        self._x[:2] = m.position
        if velocity is not None:
            self._x[2:4] = velocity
        sv = p.initial_speed_std_mps if velocity_std_mps is None else velocity_std_mps
        self._p = np.zeros((6, 6))
        self._p[:2, :2] = m.covariance
        self._p[2:4, 2:4] = sv * sv * np.eye(2)
        self._p[4:, 4:] = p.accel_std_mps2 ** 2 * np.eye(2)
        self._t = m.timestamp
        self._initialized = True
        self._hidden = False
        self._hidden_from = None
        self._manoeuvre = 1.0

    def estimate(self) -> TargetEstimate:
        """The state at the time of the last predict / update."""
        return _estimate(self._t, self._x, self._p)

    def peek(self, timestamp: float) -> TargetEstimate:
        """The state predicted to `timestamp`, without changing the filter."""
        x, p = self._predicted(timestamp)
        return _estimate(max(timestamp, self._t), x, p)

    def predict(self, timestamp: float) -> TargetEstimate:
        """Advance the filter to `timestamp` (no-op for earlier times)."""
        self._require()
        self._x, self._p = self._predicted(timestamp)
        self._t = max(timestamp, self._t)
        return self.estimate()

    def hide(self, velocity: FloatArray | None = None) -> None:
        """The target is hidden from now on: predict it straight on (at `velocity`, world
        xy m/s, where given: the caller knows better). The acceleration is set to zero
        (the manoeuvre seen last is often an artefact of the target disappearing: its
        visible part slows down) and, until the next update, the manoeuvres are
        `hidden_accel_std_mps2`."""
        self._require()
        self._hidden = True
        self._manoeuvre = 1.0
        if velocity is not None:
            self._x[2:4] = np.asarray(velocity, dtype=float)
        self._x[4:] = 0.0
        self._p[4:, :] = 0.0
        self._p[:, 4:] = 0.0
        full = self._p.copy()
        full[4:, 4:] = self.params.accel_std_mps2 ** 2 * np.eye(2)
        self._hidden_from = (self._t, full)
        self._p[4:, 4:] = self.params.hidden_accel_std_mps2 ** 2 * np.eye(2)

    def gate(self, m: GroundMeasurement) -> float:
        """Squared Mahalanobis distance of `m` from the prediction at its time (2 dof)."""
        self._require()
        return self.peek(m.timestamp).gate(m)

    def update(self, m: GroundMeasurement) -> float:
        """Predict to the measurement's time and fuse it; returns its squared Mahalanobis
        distance (before the update). The first report after `hide` that lies off the
        straight-on prediction (beyond _EMERGED_OFF_D2) is fused with the spread the
        model's own manoeuvres would have grown over the hidden time."""
        self._require()
        self.predict(m.timestamp)
        nu = m.position - self._x[:2]
        s = self._p[:2, :2] + m.covariance
        d2 = float(nu @ np.linalg.solve(s, nu))
        if self._hidden and d2 > _EMERGED_OFF_D2:
            self._p = self._manoeuvred_unseen(m.timestamp, self._p)
            s = self._p[:2, :2] + m.covariance
        self._hidden_from = None
        k = np.linalg.solve(s, self._p[:2, :]).T  # P H^T S^-1 (S symmetric)
        self._x = self._x + k @ nu
        # Joseph form: stays symmetric and positive definite over thousands of updates.
        i_kh = np.eye(6)
        i_kh[:, :2] -= k
        self._p = i_kh @ self._p @ i_kh.T + k @ m.covariance @ k.T
        self._hidden = False
        return d2

    def constrain_across(self, centre: FloatArray, axis: FloatArray, position_std_m: float,
                         velocity_std_mps: float) -> None:
        """What is known of a target moving along a line (a hidden car in a tunnel, the
        line its axis): across `axis` (world xy, unit) it lies where `centre` does, to
        within `position_std_m`, and does not move, to within `velocity_std_mps`. Fused
        as those two measurements at the filter's time (both hold at any time)."""
        self._require()
        a = np.asarray(axis, dtype=float)
        n = np.array([-a[1], a[0]]) / float(np.linalg.norm(a))
        self._fuse_along(n, centre, position_std_m, velocity_std_mps)

    def hold(self, point: FloatArray, direction: FloatArray, position_std_m: float,
             velocity_std_mps: float) -> None:
        """The hidden target did not get past `point` along `direction` (world xy): what
        was believed of its motion along that direction is replaced by "at `point`, to
        within `position_std_m`, at rest, to within `velocity_std_mps`" (a car that
        slowed in a tunnel is somewhere short of its exit, at some lower speed), its
        acceleration along it by the hidden manoeuvres'. Across it, the estimate is kept."""
        self._require()
        d = np.asarray(direction, dtype=float)
        n = d / float(np.linalg.norm(d))
        rotation = np.array([n, [-n[1], n[0]]])  # world xy -> (along, across)
        t = np.kron(np.eye(3), rotation)  # the state's three xy pairs at once
        y, q = t @ self._x, t @ self._p @ t.T
        along = [0, 2, 4]  # position, velocity, acceleration along n
        y[along] = [float(n @ np.asarray(point, dtype=float)), 0.0, 0.0]
        q[along, :] = 0.0
        q[:, along] = 0.0
        q[along, along] = [position_std_m ** 2, velocity_std_mps ** 2,
                           self.params.hidden_accel_std_mps2 ** 2]
        self._x, self._p = t.T @ y, t.T @ q @ t

    def _fuse_along(self, n: FloatArray, point: FloatArray, position_std_m: float,
                    velocity_std_mps: float) -> None:
        """Fuse "along the unit `n`, the position is `point`'s and the velocity zero" (two
        measurements of those spreads) at the filter's time."""
        h = np.zeros((2, 6))
        h[0, :2] = n
        h[1, 2:4] = n
        r = np.diag([position_std_m ** 2, velocity_std_mps ** 2])
        nu = np.array([float(n @ np.asarray(point, dtype=float)), 0.0]) - h @ self._x
        s = h @ self._p @ h.T + r
        k = np.linalg.solve(s, h @ self._p).T  # P H^T S^-1 (S symmetric)
        self._x = self._x + k @ nu
        i_kh = np.eye(6) - k @ h
        self._p = i_kh @ self._p @ i_kh.T + k @ r @ k.T

    def peek_unseen(self, timestamp: float) -> TargetEstimate:
        """`peek`, with the covariance of a hidden target widened to what the model's own
        manoeuvres would have grown since it hid (where wider): where it can be if it did
        not drive straight on. A seen target's is `peek`'s."""
        x, p = self._predicted(timestamp)
        if self._hidden:
            p = self._manoeuvred_unseen(max(timestamp, self._t), p)
        return _estimate(max(timestamp, self._t), x, p)

    # -- internals ---------------------------------------------------------------------

    def _manoeuvred_unseen(self, timestamp: float, current: FloatArray) -> FloatArray:
        """The covariance at `timestamp` (the filter predicted there) had the target kept
        the model's own manoeuvres since it hid, where that is the wider (its trace)."""
        if self._hidden_from is None:
            return current
        t0, cov = self._hidden_from
        dt = timestamp - t0
        if dt <= 0.0:
            return current
        p = self.params
        f, q = singer_matrices(dt, p.accel_std_mps2, p.accel_time_s)
        grown = _bound_velocity(f @ cov @ f.T + q, p.max_speed_mps)
        return grown if float(np.trace(grown)) > float(np.trace(current)) else current

    def _require(self) -> None:
        if not self._initialized:
            raise RuntimeError("TargetFilter: no track yet; initialize() it from a "
                               "measurement first")

    def _predicted(self, timestamp: float) -> tuple[FloatArray, FloatArray]:
        """The state at `timestamp`, in steps of at most _MAX_STEP_S (more for very long
        gaps) so the speed bound holds along the way, not only at the end."""
        dt = timestamp - self._t
        x, cov = self._x.copy(), self._p.copy()
        if dt <= 0.0:
            return x, cov
        p = self.params
        accel = p.hidden_accel_std_mps2 if self._hidden else p.accel_std_mps2 * self._manoeuvre
        steps = min(math.ceil(dt / _MAX_STEP_S), _MAX_STEPS)
        key = (round(dt / steps, 9), accel)  # to the nanosecond: frame times differ in ulps
        matrices = self._matrices.get(key)
        if matrices is None:
            # Frames come at a steady rate: the same few steps (a frame's interval, the
            # command's lead) again and again.
            if len(self._matrices) >= _MATRIX_CACHE:
                self._matrices.clear()
            matrices = self._matrices[key] = singer_matrices(key[0], accel, p.accel_time_s)
        f, q = matrices
        for _ in range(steps):
            x = f @ x
            cov = _bound_velocity(f @ cov @ f.T + q, p.max_speed_mps)
        return x, cov


def singer_matrices(dt: float, accel_std: float, tau: float) -> tuple[FloatArray, FloatArray]:
    """Transition F and process noise Q (6x6, order x, y, vx, vy, ax, ay) of Singer's
    model over dt: acceleration decaying as exp(-dt / tau), driven by white noise of
    spectral density 2 accel_std^2 / tau (Singer 1970; Bar-Shalom, Li & Kirubarajan,
    Estimation with Applications to Tracking and Navigation, sec. 8.2.3)."""
    a = math.exp(-dt / tau)
    f1 = np.array([[1.0, dt, tau * tau * (dt / tau - 1.0 + a)],
                   [0.0, 1.0, tau * (1.0 - a)],
                   [0.0, 0.0, a]])
    q1 = _singer_q(dt, tau) * (2.0 * accel_std * accel_std / tau)
    f = np.zeros((6, 6))
    q = np.zeros((6, 6))
    for axis in (0, 1):
        idx = [_POS[axis], _VEL[axis], _ACC[axis]]
        f[np.ix_(idx, idx)] = f1
        q[np.ix_(idx, idx)] = q1
    return f, q


def _singer_q(dt: float, tau: float) -> FloatArray:
    """The integral over [0, dt] of phi(s) phi(s)^T, phi(s) = e^{A s} b the response of
    (position, velocity, acceleration) to a unit impulse of the acceleration's noise.
    The closed form cancels catastrophically for dt << tau, so there 8-point Gauss-Legendre
    quadrature of the (entire) integrand, written with expm1, is used instead."""
    b = 1.0 / tau
    x = dt * b
    if x < 0.5:
        nodes, weights = _gauss_legendre(8)
        s = 0.5 * dt * (nodes + 1.0)
        e = np.expm1(-s * b)  # e^{-s/tau} - 1
        phi = np.stack([tau * tau * (s * b + e), -tau * e, e + 1.0])  # (3, 8)
        return np.asarray((phi * (0.5 * dt * weights)) @ phi.T)
    e1, e2 = math.exp(-x), math.exp(-2 * x)
    q11 = (1 - e2 + 2 * x + 2 * x ** 3 / 3 - 2 * x * x - 4 * x * e1) / (2 * b ** 5)
    q12 = (e2 + 1 - 2 * e1 + 2 * x * e1 - 2 * x + x * x) / (2 * b ** 4)
    q13 = (1 - e2 - 2 * x * e1) / (2 * b ** 3)
    q22 = (4 * e1 - 3 - e2 + 2 * x) / (2 * b ** 3)
    q23 = (e2 + 1 - 2 * e1) / (2 * b * b)
    q33 = (1 - e2) / (2 * b)
    return np.array([[q11, q12, q13], [q12, q22, q23], [q13, q23, q33]])


@cache
def _gauss_legendre(n: int) -> tuple[FloatArray, FloatArray]:
    """Nodes and weights of n-point Gauss-Legendre quadrature on [-1, 1], computed once:
    the prediction's step changes with every frame's lead, so its matrices are rebuilt
    about once a frame, and numpy's leggauss was most of that cost."""
    nodes, weights = np.polynomial.legendre.leggauss(n)
    nodes.setflags(write=False)
    weights.setflags(write=False)
    return nodes, weights


def _bound_velocity(p: FloatArray, max_speed: float) -> FloatArray:
    """Scale the velocity block (and its correlations) so that no axis's variance
    exceeds max_speed^2: a bound on what the target can do, not a statistical claim."""
    var = np.diag(p)[2:4]
    limit = max_speed * max_speed
    if var.max() <= limit:
        return p
    scale = np.ones(6)
    scale[2:4] = np.sqrt(np.minimum(1.0, limit / np.maximum(var, 1e-12)))
    return p * np.outer(scale, scale)


def _estimate(t: float, x: FloatArray, p: FloatArray) -> TargetEstimate:
    return TargetEstimate(t, x[:2].copy(), x[2:4].copy(), x[4:].copy(), p.copy())
