"""Scripted target motion: functions of simulated time -> pose (x, y, z, yaw).

Targets are kinematic (MuJoCo mocap bodies), so a pose depends only on time (and,
for the hand-moved brick, on the seeded schedule of pushes): any moment can be
evaluated in any order, and the same scenario and seed give the same motion.
"""

from __future__ import annotations

import bisect
import math
from typing import Protocol

import numpy as np

from fan_sim.scenario import BurstsMotion, PathMotion, StillMotion, TargetSpec

PATH_RESOLUTION_M = 0.01  # arc-length step of the resampled path


class Trajectory(Protocol):
    def pose(self, t: float) -> tuple[float, float, float, float]:
        """(x, y, z, yaw) in the world frame at simulated time t (s)."""
        ...


class StillTrajectory:
    def __init__(self, position: tuple[float, ...], yaw: float) -> None:
        z = position[2] if len(position) == 3 else 0.0
        self._pose = (float(position[0]), float(position[1]), float(z), float(yaw))

    def pose(self, t: float) -> tuple[float, float, float, float]:
        return self._pose


class SpeedProfile:
    """Distance travelled along a path for a piecewise-linear speed over time."""

    def __init__(self, points: list[tuple[float, float]]) -> None:
        self.times = [float(p[0]) for p in points]
        self.speeds = [float(p[1]) for p in points]
        self._dist = [0.0]
        for k in range(len(points) - 1):
            dt = self.times[k + 1] - self.times[k]
            self._dist.append(self._dist[-1] + 0.5 * (self.speeds[k] + self.speeds[k + 1]) * dt)

    @classmethod
    def ramp(cls, speed: float, start_s: float, accel: float) -> SpeedProfile:
        if speed <= 0.0:
            return cls([(0.0, 0.0)])
        return cls([(start_s, 0.0), (start_s + speed / accel, speed)])

    def distance(self, t: float) -> float:
        times = self.times
        if t <= times[0]:
            return 0.0
        k = bisect.bisect_right(times, t) - 1
        dt = t - times[k]
        if k == len(times) - 1:
            return self._dist[k] + self.speeds[k] * dt
        slope = (self.speeds[k + 1] - self.speeds[k]) / (times[k + 1] - times[k])
        return self._dist[k] + self.speeds[k] * dt + 0.5 * slope * dt * dt

    def speed(self, t: float) -> float:
        return float(np.interp(t, self.times, self.speeds, left=0.0))


def _catmull_rom(points: np.ndarray, closed: bool, step_m: float = 0.005) -> np.ndarray:
    """Centripetal Catmull-Rom through `points` (N, 3): passes every waypoint, no loops."""
    pts = np.asarray(points, dtype=float)
    if closed:
        ext = np.vstack([pts[-1], pts, pts[0], pts[1]])
    else:
        ext = np.vstack([2 * pts[0] - pts[1], pts, 2 * pts[-1] - pts[-2]])
    out = []
    for i in range(1, len(ext) - 2):
        p0, p1, p2, p3 = ext[i - 1], ext[i], ext[i + 1], ext[i + 2]
        t0 = 0.0
        t1 = t0 + max(float(np.linalg.norm(p1 - p0)), 1e-9) ** 0.5
        t2 = t1 + max(float(np.linalg.norm(p2 - p1)), 1e-9) ** 0.5
        t3 = t2 + max(float(np.linalg.norm(p3 - p2)), 1e-9) ** 0.5
        samples = max(8, int(np.linalg.norm(p2 - p1) / step_m))  # dense: smooth tangents
        t = np.linspace(t1, t2, samples, endpoint=False)[:, None]
        a1 = (t1 - t) / (t1 - t0) * p0 + (t - t0) / (t1 - t0) * p1
        a2 = (t2 - t) / (t2 - t1) * p1 + (t - t1) / (t2 - t1) * p2
        a3 = (t3 - t) / (t3 - t2) * p2 + (t - t2) / (t3 - t2) * p3
        b1 = (t2 - t) / (t2 - t0) * a1 + (t - t0) / (t2 - t0) * a2
        b2 = (t3 - t) / (t3 - t1) * a2 + (t - t1) / (t3 - t1) * a3
        out.append((t2 - t) / (t2 - t1) * b1 + (t - t1) / (t2 - t1) * b2)
    out.append(pts[:1] if closed else pts[-1:])
    return np.vstack(out)


class PathTrajectory:
    """Moves along a polyline or spline at the speed profile; loops when closed,
    stops at the last waypoint when open. Heading follows the path's tangent."""

    def __init__(self, motion: PathMotion, default_z: float = 0.0) -> None:
        z = motion.height_m if motion.height_m is not None else default_z
        pts = np.array([[w[0], w[1], w[2] if len(w) == 3 else z] for w in motion.waypoints])
        if motion.interpolation == "spline":
            dense = _catmull_rom(pts, motion.closed)
        else:
            dense = np.vstack([pts, pts[:1]]) if motion.closed else pts
        seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(s[-1])
        self.closed = motion.closed
        n = max(int(math.ceil(self.length / PATH_RESOLUTION_M)), 1)
        su = np.linspace(0.0, self.length, n + 1)
        xyz = np.stack([np.interp(su, s, dense[:, k]) for k in range(3)], axis=1)
        d = np.gradient(xyz[:, :2], axis=0)
        if self.closed:  # tangent across the seam from both sides
            d[0] = d[-1] = xyz[1, :2] - xyz[-2, :2]
        yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        self._ds = self.length / n
        # Plain lists: scalar lookups in lists are much cheaper than in numpy arrays.
        self._x, self._y, self._z = xyz[:, 0].tolist(), xyz[:, 1].tolist(), xyz[:, 2].tolist()
        self._yaw = yaw.tolist()
        self.profile = (SpeedProfile(list(motion.speed_profile))
                        if motion.speed_profile is not None
                        else SpeedProfile.ramp(motion.speed_mps, motion.start_s, motion.accel_mps2))

    def position_at_distance(self, s: float) -> tuple[float, float, float, float]:
        if self.closed:
            s %= self.length
        else:
            s = min(max(s, 0.0), self.length)
        f = s / self._ds
        i = min(int(f), len(self._x) - 2)
        a = f - i
        b = 1.0 - a
        x, y, z, w = self._x, self._y, self._z, self._yaw
        return (b * x[i] + a * x[i + 1], b * y[i] + a * y[i + 1], b * z[i] + a * z[i + 1],
                b * w[i] + a * w[i + 1])

    def pose(self, t: float) -> tuple[float, float, float, float]:
        return self.position_at_distance(self.profile.distance(t))

    def points(self) -> np.ndarray:
        """(N, 3) the whole resampled path (for plots and metrics)."""
        return np.stack([self._x, self._y, self._z], axis=1)


def _min_jerk(a: float) -> float:
    return a * a * a * (10.0 + a * (-15.0 + 6.0 * a))


class BurstsTrajectory:
    """Still, then pushed by hand: a random distance and turn over a short time with a
    smooth (minimum-jerk) profile, again after a random pause. The pushes are drawn
    from `rng` on demand in time order, so the motion depends only on the seed."""

    def __init__(self, motion: BurstsMotion, rng: np.random.Generator) -> None:
        self._m = motion
        self._rng = rng
        x, y = motion.start
        self._starts: list[float] = []  # push start times
        self._pushes: list[tuple[float, ...]] = []  # t0, duration, x0, y0, yaw0, dx, dy, dyaw
        self._end = (float(x), float(y), math.radians(motion.yaw_deg))
        self._next_t = float(motion.first_s)

    def _extend(self, t: float) -> None:
        m, rng = self._m, self._rng
        while self._next_t <= t:
            x0, y0, w0 = self._end
            duration = float(rng.uniform(*m.push_s))
            dist = float(rng.uniform(*m.distance_m))
            turn = math.radians(float(rng.uniform(-m.turn_deg, m.turn_deg)))
            x1, y1 = self._destination(x0, y0, dist, float(rng.uniform(-math.pi, math.pi)))
            self._starts.append(self._next_t)
            self._pushes.append((self._next_t, duration, x0, y0, w0, x1 - x0, y1 - y0, turn))
            self._end = (x1, y1, w0 + turn)
            self._next_t += duration + float(rng.uniform(*m.pause_s))

    def _destination(self, x0: float, y0: float, dist: float, heading: float
                     ) -> tuple[float, float]:
        ax0, ay0, ax1, ay1 = self._m.area
        for k in range(8):  # rotate the direction until the push stays inside the area
            h = heading + k * math.pi / 4
            x1, y1 = x0 + dist * math.cos(h), y0 + dist * math.sin(h)
            if ax0 <= x1 <= ax1 and ay0 <= y1 <= ay1:
                return x1, y1
        cx, cy = 0.5 * (ax0 + ax1), 0.5 * (ay0 + ay1)  # cornered: push toward the middle
        h = math.atan2(cy - y0, cx - x0)
        d = min(dist, math.hypot(cx - x0, cy - y0))
        return x0 + d * math.cos(h), y0 + d * math.sin(h)

    def pose(self, t: float) -> tuple[float, float, float, float]:
        self._extend(t)
        k = bisect.bisect_right(self._starts, t) - 1
        if k < 0:
            x, y = self._m.start
            return (float(x), float(y), 0.0, math.radians(self._m.yaw_deg))
        t0, dur, x0, y0, w0, dx, dy, dw = self._pushes[k]
        a = _min_jerk(min((t - t0) / dur, 1.0))
        return (x0 + a * dx, y0 + a * dy, 0.0, w0 + a * dw)

    def pushes(self, until_s: float) -> list[tuple[float, float]]:
        """(start_s, end_s) of every push that starts before `until_s`."""
        self._extend(until_s)
        return [(p[0], p[0] + p[1]) for p in self._pushes if p[0] < until_s]


def make_trajectory(target: TargetSpec, seed: int, index: int) -> Trajectory:
    """The trajectory of one target; `index` separates the random streams of targets."""
    m = target.motion
    if isinstance(m, StillMotion):
        return StillTrajectory(m.position, math.radians(m.yaw_deg))
    if isinstance(m, PathMotion):
        return PathTrajectory(m)
    if isinstance(m, BurstsMotion):
        return BurstsTrajectory(m, np.random.default_rng([seed, index]))
    raise TypeError(f"unknown motion {type(m).__name__}")
