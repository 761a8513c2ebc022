"""Keep the target in view: a tilt budget for a rigidly mounted camera.

To accelerate, a multicopter tilts its thrust towards the acceleration, and a camera
fixed to its body tilts with it: accelerating towards a target that sits near the
image's edge throws it out of the image, the follower loses it, hovers, re-detects it
and accelerates again. `ViewBudget.limit` bounds the commanded velocity so that the
acceleration it will cause - (command - velocity) / velocity_time_constant_s, the
vehicle's velocity loop seen as a first-order lag - tilts the camera at most so far that
the target's (predicted) position stays inside the image, less a margin.

The check is the projection itself, not a small-angle formula: for a candidate
acceleration, the body attitude that produces it (thrust along (a_x, a_y, g), heading
kept), the camera pose from the `CameraMount`, and the target's pixel. Each horizontal
axis of the heading frame is scaled back, by bisection, until the pixel stays inside.

When the target is already outside the margin with the vehicle level, the budget only
refuses what would push it further out, and when it is outside the image altogether it
refuses nothing: there is nothing in view to keep, and catching up is what brings it back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fan_core.control.servo import CameraMount
from fan_core.types import CameraIntrinsics, FloatArray

GRAVITY = 9.81
_BISECTIONS = 8


def attitude_for_acceleration(accel_xy: FloatArray, yaw: float) -> FloatArray:
    """Body-to-world rotation of a multicopter at heading `yaw` whose thrust produces the
    horizontal acceleration `accel_xy` (m/s^2) at constant altitude: body z along
    (a_x, a_y, g), body x the heading's direction made orthogonal to it."""
    ax, ay = float(accel_xy[0]), float(accel_xy[1])
    n = math.sqrt(ax * ax + ay * ay + GRAVITY * GRAVITY)
    zx, zy, zz = ax / n, ay / n, GRAVITY / n
    hx, hy = math.cos(yaw), math.sin(yaw)
    # y = z x heading (heading has no z component), normalised; x = y x z.
    yx, yy, yz = -zz * hy, zz * hx, zx * hy - zy * hx
    m = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / m, yy / m, yz / m
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    return np.array([[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]])


@dataclass(frozen=True)
class ViewBudget:
    """intrinsics / mount: the camera. margin: fraction of the half width / height kept
    free at each edge, and pad_px more (the target's half size, so its mask is not cut).
    time_constant_s: the vehicle's velocity response."""

    intrinsics: CameraIntrinsics
    mount: CameraMount
    margin: float = 0.05
    time_constant_s: float = 0.4
    pad_px: float = 0.0

    def violation(self, target_w: FloatArray, position: FloatArray, yaw: float,
                  accel_xy: FloatArray) -> float:
        """How far the target's pixel lies outside the margin box (as a fraction of the
        half-size; <= 0 inside), at the attitude that accelerates at `accel_xy`."""
        r_wb = attitude_for_acceleration(accel_xy, yaw)
        r_wc = r_wb @ self.mount.rotation
        p_cam = r_wc.T @ (np.asarray(target_w, dtype=float) - position - r_wb @ self.mount.offset)
        if p_cam[2] <= 1e-6:
            return math.inf
        k = self.intrinsics
        u = k.fx * p_cam[0] / p_cam[2] + k.cx
        v = k.fy * p_cam[1] / p_cam[2] + k.cy
        hw, hh = 0.5 * k.width, 0.5 * k.height
        # Distance beyond each edge of the box shrunk by the margin and the pad, as a
        # fraction of the half-size: 0 on the box's edge, (margin + pad) on the image's.
        du = (abs(u - hw) + self.pad_px) / hw - (1.0 - self.margin)
        dv = (abs(v - hh) + self.pad_px) / hh - (1.0 - self.margin)
        return float(max(du, dv))

    def _outside_image(self, violation: float) -> float:
        k = self.intrinsics
        return violation >= self.margin + self.pad_px / (0.5 * max(k.width, k.height))

    def limit(self, command_xy: FloatArray, velocity_xy: FloatArray, target_w: FloatArray,
              position: FloatArray, yaw: float) -> FloatArray:
        """The horizontal velocity command, scaled back along each heading axis so that
        the acceleration it causes keeps the target at `target_w` (world, 3-D) in view."""
        level = self.violation(target_w, position, yaw, np.zeros(2))
        if not math.isfinite(level) or self._outside_image(level):
            return np.asarray(command_xy, dtype=float)  # out of the image: nothing to keep
        allowed = max(level, 0.0) + 1e-9
        tau = self.time_constant_s
        wanted = (np.asarray(command_xy, dtype=float) - np.asarray(velocity_xy, dtype=float)) / tau
        axes = (np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)]))
        accel = np.zeros(2)
        for axis in axes:
            part = float(wanted @ axis) * axis
            accel = accel + part * self._scale(target_w, position, yaw, accel, part, allowed)
        return np.asarray(velocity_xy, dtype=float) + tau * accel

    def _scale(self, target_w: FloatArray, position: FloatArray, yaw: float, base: FloatArray,
               part: FloatArray, allowed: float) -> float:
        """The largest s in [0, 1] with violation(base + s part) <= allowed (bisection)."""
        if not part.any() or self.violation(target_w, position, yaw, base + part) <= allowed:
            return 1.0
        lo, hi = 0.0, 1.0
        for _ in range(_BISECTIONS):
            mid = 0.5 * (lo + hi)
            if self.violation(target_w, position, yaw, base + mid * part) <= allowed:
                lo = mid
            else:
                hi = mid
        return lo
