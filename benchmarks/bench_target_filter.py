"""Accuracy of target motion models on the shipped tracks (prints figures, asserts nothing).

    python benchmarks/bench_target_filter.py [--noise 0.02] [--seeds 3]

Why fan_core.estimation uses Singer's model. The targets' true paths come from the
scenarios (rc_car: 1 m/s with gentle turns; fast_car: 2.8 m/s on 1 m corners; stop_go: a
car that brakes to a standstill and starts again), sampled at 30 Hz with Gaussian noise
of --noise metres (a mask centroid at 4 m is 1-2 cm). Each model is a Kalman filter of
that noise; per track it prints:

- vel: RMS velocity error (m/s) - what the feedforward adds to the command;
- lag: mean position error (m);
- pred: mean error (m) of the position predicted 1 s ahead from each state, the way the
  follower coasts through an occlusion (fan_core's filter: `hide()`, straight on);
- out: share (%) of measurements beyond the 4-sigma gate - true target reports the
  identity gate would refuse.

Models: constant velocity (CV, white-noise acceleration q), constant acceleration (CA,
white-noise jerk q) and fan_core's TargetFilter (Singer: acceleration std, time constant).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from fan_core.estimation.target_filter import (  # noqa: E402
    FilterParams,
    GroundMeasurement,
    TargetFilter,
)
from fan_sim.scenario import load_scenario  # noqa: E402
from fan_sim.targets.motion import make_trajectory  # noqa: E402

RATE_HZ = 30.0
GATE = 4.0
TRACKS = ("rc_car", "fast_car", "stop_go")


class _Linear:
    """A textbook linear Kalman filter: CV (order 2) or CA (order 3) per axis."""

    def __init__(self, order: int, q: float, noise: float) -> None:
        self.order, self.q, self.r = order, q, noise * noise
        self.x: np.ndarray | None = None
        self.p = np.eye(2 * order)
        self.t = 0.0

    def _fq(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        if self.order == 2:
            f1 = np.array([[1.0, dt], [0.0, 1.0]])
            q1 = self.q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
        else:
            f1 = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
            q1 = self.q * np.array([[dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6],
                                    [dt ** 4 / 8, dt ** 3 / 3, dt ** 2 / 2],
                                    [dt ** 3 / 6, dt ** 2 / 2, dt]])
        return np.kron(np.eye(2), f1), np.kron(np.eye(2), q1)  # order (x..., y...)

    def update(self, t: float, z: np.ndarray) -> float:
        n = self.order
        h = np.zeros((2, 2 * n))
        h[0, 0] = h[1, n] = 1.0
        if self.x is None:
            self.x = np.zeros(2 * n)
            self.x[0], self.x[n] = z
            self.p = np.eye(2 * n) * 1.0
            self.p[0, 0] = self.p[n, n] = self.r
            self.t = t
            return 0.0
        f, q = self._fq(t - self.t)
        self.x, self.p, self.t = f @ self.x, f @ self.p @ f.T + q, t
        s = h @ self.p @ h.T + self.r * np.eye(2)
        nu = z - h @ self.x
        d2 = float(nu @ np.linalg.solve(s, nu))
        k = self.p @ h.T @ np.linalg.inv(s)
        self.x = self.x + k @ nu
        self.p = (np.eye(2 * n) - k @ h) @ self.p
        return d2

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        assert self.x is not None
        n = self.order
        return np.array([self.x[0], self.x[n]]), np.array([self.x[1], self.x[n + 1]])

    def predict(self, ahead: float) -> np.ndarray:
        pos, vel = self.state()
        return pos + vel * ahead  # straight on, as the follower coasts


class _Singer:
    """fan_core's TargetFilter behind the same three calls."""

    def __init__(self, params: FilterParams, noise: float) -> None:
        self.f = TargetFilter(params)
        self.r = noise * noise

    def update(self, t: float, z: np.ndarray) -> float:
        m = GroundMeasurement(t, z, self.r * np.eye(2))
        if not self.f.initialized:
            self.f.initialize(m)
            return 0.0
        return self.f.update(m)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        e = self.f.estimate()
        return e.position, e.velocity

    def predict(self, ahead: float) -> np.ndarray:
        hidden = self.f.copy()
        hidden.hide()
        return hidden.peek(self.f.timestamp + ahead).position


def _truth(name: str, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    sc = load_scenario(name)
    index = next(i for i, t in enumerate(sc.targets) if t.name == sc.target_name)
    traj = make_trajectory(sc.targets[index], sc.scenario.seed, index)
    ts = np.arange(t0, t1, 1.0 / RATE_HZ)
    pos = np.array([traj.pose(float(t))[:2] for t in ts])
    return ts, pos, np.gradient(pos, ts, axis=0)


def _score(make: Callable[[], object], ts: np.ndarray, pos: np.ndarray, vel: np.ndarray,
           noise: float, seeds: int) -> tuple[float, float, float, float]:
    vel_sq, lag, pred, out, n = 0.0, 0.0, 0.0, 0, 0
    ahead = int(RATE_HZ)
    preds = 0
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        f = make()
        for k, t in enumerate(ts):
            d2 = f.update(float(t), pos[k] + rng.normal(0.0, noise, 2))  # type: ignore[attr-defined]
            p, v = f.state()  # type: ignore[attr-defined]
            if k < RATE_HZ:  # settling
                continue
            n += 1
            vel_sq += float(np.sum((v - vel[k]) ** 2))
            lag += float(np.linalg.norm(p - pos[k]))
            out += d2 > GATE * GATE
            if k + ahead < len(ts):
                pred += float(np.linalg.norm(f.predict(1.0) - pos[k + ahead]))  # type: ignore[attr-defined]
                preds += 1
    return (float(np.sqrt(vel_sq / n)), lag / n, pred / max(preds, 1), 100.0 * out / n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--noise", type=float, default=0.02, help="measurement noise (m)")
    ap.add_argument("--seeds", type=int, default=3, help="noise draws per track")
    ap.add_argument("--seconds", type=float, default=30.0, help="length of each track (s)")
    args = ap.parse_args()
    noise = args.noise
    tracks = {name: _truth(name, 8.0, 8.0 + args.seconds) for name in TRACKS}
    models: list[tuple[str, Callable[[], object]]] = [
        *[(f"CV q={q:g}", lambda q=q: _Linear(2, q, noise)) for q in (0.5, 2.0, 8.0, 20.0)],
        *[(f"CA q={q:g}", lambda q=q: _Linear(3, q, noise)) for q in (5.0, 20.0, 100.0)],
        *[(f"Singer {a:g} m/s2, {tau:g} s",
           lambda a=a, tau=tau: _Singer(FilterParams(accel_std_mps2=a, accel_time_s=tau), noise))
          for a, tau in ((1.0, 0.5), (2.0, 0.5), (3.0, 0.5), (2.0, 1.0))],
    ]
    print(f"measurement noise {noise} m at {RATE_HZ:g} Hz, {args.seeds} draws, "
          f"{args.seconds:g} s per track; gate {GATE:g} sigma")
    head = "".join(f" | {name:^27}" for name in TRACKS)
    print(f"{'model':24}{head}")
    print(f"{'':24}" + " | vel   lag   pred  out%  " * len(TRACKS))
    for label, make in models:
        cells = []
        for name in TRACKS:
            ts, pos, vel = tracks[name]
            v, lag, pred, out = _score(make, ts, pos, vel, noise, args.seeds)
            cells.append(f" | {v:4.2f} {lag:5.3f} {pred:5.2f} {out:4.1f} ")
        print(f"{label:24}{''.join(cells)}")


if __name__ == "__main__":
    main()
