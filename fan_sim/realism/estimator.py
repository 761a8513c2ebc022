"""The estimated pose: what the follower reads of the vehicle's state on hardware.

A real follower gets the autopilot's state estimate over telemetry: sampled at the
stream's rate, some tens of milliseconds old, and off the truth by the estimator's
error, which wanders slowly (GPS and baro drift, heading from the magnetometer) under
some white noise. `EstimatedPose` is the follower's Vehicle in the in-process
simulation: it samples the true state on the timeline at `rate_hz`, adds the errors, and
answers `state()` with the newest sample at least `lag_s` old. The SimVehicle's own
controller still flies on the truth (as PX4's does on its own estimate), and commands
pass through. Under PX4 SITL the follower already reads EKF2's output, so this is not
used there.

Errors (all seeded):
- position: per axis, a mean-reverting drift (Ornstein-Uhlenbeck, std
  `position_drift_m` horizontally, `altitude_drift_m` vertically, correlation time
  `drift_tau_s`) plus white noise `position_noise_m`;
- velocity: white noise `velocity_noise_mps` (the drift's own rate, at most
  std / tau, is below it for GPS-grade values);
- attitude: a small rotation in the body frame from roll, pitch and yaw errors, each a
  drift (`attitude_drift_deg`, `yaw_drift_deg`, `attitude_tau_s`) plus white noise
  `attitude_noise_deg`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace

import numpy as np

from fan_core.geometry import quat_multiply
from fan_core.types import VehicleState, VelocityCommand
from fan_core.vehicle.base import Vehicle
from fan_sim.realism.config import EstimatorSection
from fan_sim.realism.processes import rotation_vector_quat
from fan_sim.realism.timeline import TIME_EPS, CostMeter, Timeline

# Telemetry kept for `states_since`: a follower reads at perception's rate (1.7 s per
# frame at the slowest profile's detections).
_KEEP_S = 2.0


class StateErrors:
    """The estimator's errors, one draw per sample at `rate_hz`. The drifts are one
    Ornstein-Uhlenbeck vector (x, y, z position; roll, pitch, yaw), stepped exactly."""

    def __init__(self, cfg: EstimatorSection, rng: np.random.Generator) -> None:
        dt = 1.0 / cfg.rate_hz
        std = np.array([cfg.position_drift_m, cfg.position_drift_m, cfg.altitude_drift_m,
                        *np.radians([cfg.attitude_drift_deg, cfg.attitude_drift_deg,
                                     cfg.yaw_drift_deg])])
        tau = np.array([cfg.drift_tau_s] * 3 + [cfg.attitude_tau_s] * 3)
        self._a = np.exp(-dt / tau)
        self._b = std * np.sqrt(1.0 - self._a ** 2)
        self._rng = rng
        self._drift = std * rng.standard_normal(6)  # in the stationary distribution
        self._noise = np.repeat([cfg.position_noise_m, cfg.velocity_noise_mps,
                                 math.radians(cfg.attitude_noise_deg)], 3)

    def apply(self, truth: VehicleState) -> VehicleState:
        n = self._rng.standard_normal(15)  # one draw for all: drifts 6, white noise 9
        self._drift = self._a * self._drift + self._b * n[:6]
        white = self._noise * n[6:]
        angles = self._drift[3:] + white[6:]
        quaternion = quat_multiply(truth.quaternion, rotation_vector_quat(angles))
        return replace(truth, position=truth.position + self._drift[:3] + white[:3],
                       velocity=truth.velocity + white[3:6],
                       quaternion=quaternion / math.sqrt(float(quaternion @ quaternion)))


class EstimatedPose(Vehicle):
    """The in-process vehicle as telemetry shows it: sampled, late and in error."""

    def __init__(self, inner: Vehicle, timeline: Timeline, cfg: EstimatorSection,
                 rng: np.random.Generator, meter: CostMeter | None = None) -> None:
        self.inner = inner
        self.timeline = timeline
        self.cfg = cfg
        self.errors = StateErrors(cfg, rng)
        self.meter = meter or CostMeter()
        self._period = 1.0 / cfg.rate_hz
        self._samples: deque[VehicleState] = deque()
        self._next = 0
        self._start = timeline.now
        self._sample()

    def _sample(self) -> None:
        with self.meter.measure("estimator"):
            sample = self.errors.apply(self.inner.state())
            self._samples.append(sample)
            # Keep what a read `lag_s` from now may still need, and the samples a
            # follower reading at perception's rate has not fetched yet (states_since).
            keep_after = self.timeline.now - self.cfg.lag_s - max(2 * self._period,
                                                                  _KEEP_S)
            while len(self._samples) > 1 and self._samples[1].timestamp <= keep_after:
                self._samples.popleft()
            self._next += 1
            self.timeline.schedule(self._start + self._next * self._period, self._sample)

    def state(self) -> VehicleState:
        """The newest sample at least `lag_s` old (the oldest one, early on)."""
        wanted = self.timeline.now - self.cfg.lag_s + TIME_EPS
        chosen = self._samples[0]
        for sample in self._samples:
            if sample.timestamp > wanted:
                break
            chosen = sample
        return chosen

    def states_since(self, t: float) -> list[VehicleState]:
        """The samples already delivered (at least `lag_s` old) stamped after `t`: the
        telemetry stream a MAVLink adapter keeps between two reads."""
        wanted = self.timeline.now - self.cfg.lag_s + TIME_EPS
        return [s for s in self._samples if t < s.timestamp <= wanted]

    def takeoff(self, altitude_m: float) -> None:
        self.inner.takeoff(altitude_m)

    def send_velocity(self, command: VelocityCommand) -> None:
        self.inner.send_velocity(command)

    def hold(self) -> None:
        self.inner.hold()

    def land(self) -> None:
        self.inner.land()

    def close(self) -> None:
        """The inner vehicle belongs to whoever made it: nothing to release here."""
