"""What the follower's world-frame estimate tells perception about the next frame.

The follower predicts the target's ground position to the frame's time and projects it,
with its covariance, through the camera: `TargetPrior` is that prediction in pixels. The
tracker associates and the re-detection accepts only candidates inside its Mahalanobis
gate (the identity check of motion), and never one in a known look-alike's place
(`avoid_px`). Without a prior (perception used on its own, e.g. on a video) the tracker
falls back to its image-space motion model.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fan_core.types import FloatArray


@dataclass(frozen=True)
class Lookalike:
    """An object like the target seen in a frame but not taken as the target: its mask
    centroid (u, v) and area (pixels)."""

    centroid: tuple[float, float]
    area_px: float


@dataclass(frozen=True)
class TargetPrior:
    """center_px: the predicted position (may lie outside the image); None: no position
    (search the whole frame). covariance_px: its 2x2 covariance (pixels^2), including the
    measurement's. gate_sigma: candidates farther than this many standard deviations are
    not the target. px_per_m: ground scale at the target. avoid_px: (u, v, radius) of
    known look-alikes: a candidate centred inside one is that look-alike, not the target.
    rest_px: (pixel, covariance) of where the target would be had it stopped at its last
    sighting, the prediction having run on: a second gate (a target can brake harder than
    its motion model lets the prediction follow); inside either gate is inside. admits:
    the follower's own check of a candidate's centre pixel, beyond the gate (None: none):
    while the target is hidden, that it comes out from under what hid it; a candidate it
    refuses is not the target (reported as a look-alike, so the follower can watch it)."""

    center_px: tuple[float, float] | None = None
    covariance_px: FloatArray | None = None
    gate_sigma: float = 4.0
    px_per_m: float | None = None
    avoid_px: tuple[tuple[float, float, float], ...] = ()
    rest_px: tuple[tuple[float, float], FloatArray] | None = None
    admits: Callable[[tuple[float, float]], bool] | None = None

    @property
    def positioned(self) -> bool:
        return self.center_px is not None and self.covariance_px is not None

    @property
    def radius_px(self) -> float:
        """Radius of the gate along its widest axis (inf without a position)."""
        if self.covariance_px is None or self.center_px is None:
            return math.inf
        radius = self.gate_sigma * _spread(self.covariance_px)
        if self.rest_px is not None:
            (u, v), cov = self.rest_px
            reach = math.hypot(u - self.center_px[0], v - self.center_px[1]) + \
                self.gate_sigma * _spread(cov)
            radius = max(radius, reach)
        return radius

    def distance(self, point: tuple[float, float] | FloatArray) -> float:
        """Mahalanobis distance (standard deviations) of a pixel from the prediction;
        0 without a position."""
        if self.center_px is None or self.covariance_px is None:
            return 0.0
        return _mahalanobis(point, self.center_px, self.covariance_px)

    def contains(self, point: tuple[float, float] | FloatArray) -> bool:
        if self.distance(point) <= self.gate_sigma:
            return True
        return self.rest_px is not None and \
            _mahalanobis(point, *self.rest_px) <= self.gate_sigma

    def avoided(self, point: tuple[float, float] | FloatArray) -> bool:
        """True when the pixel lies on a known look-alike."""
        u, v = float(point[0]), float(point[1])
        return any(math.hypot(u - a, v - b) <= r for a, b, r in self.avoid_px)

    def admitted(self, point: tuple[float, float] | FloatArray) -> bool:
        """Not refused by the follower's own check (`admits`)."""
        return self.admits is None or self.admits((float(point[0]), float(point[1])))

    def accepts(self, point: tuple[float, float] | FloatArray) -> bool:
        """Inside the gate, not on a known look-alike and admitted."""
        return self.contains(point) and not self.avoided(point) and self.admitted(point)

    def accepts_split(self, part: tuple[float, float], rest: tuple[float, float]) -> bool:
        """A merged mask split in two (the target's part and a look-alike's, touching):
        the part inside the gate, and no known look-alike on it that is nearer to it than
        to the rest. A look-alike's remembered place, learnt while the two were one mask,
        may cover both; it is the rest's when nearer to it."""
        if not self.contains(part) or not self.admitted(part):
            return False
        for a, b, r in self.avoid_px:
            d_part = math.hypot(part[0] - a, part[1] - b)
            if d_part <= r and d_part < math.hypot(rest[0] - a, rest[1] - b):
                return False
        return True


def _spread(covariance: FloatArray) -> float:
    """Standard deviation along a covariance's widest axis."""
    return math.sqrt(max(float(np.linalg.eigvalsh(covariance)[-1]), 0.0))


def _mahalanobis(point: tuple[float, float] | FloatArray, centre: tuple[float, float],
                 covariance: FloatArray) -> float:
    d = np.asarray(point, dtype=float) - np.asarray(centre)
    return math.sqrt(max(float(d @ np.linalg.solve(covariance, d)), 0.0))
