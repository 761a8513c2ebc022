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
kept), the camera pose from the `CameraMount` (on a gimbal, where its joints settle for
that attitude), and the target's pixel. Each horizontal
axis of the heading frame is scaled back (eleven scales from 0 to 1 are tried) to the
largest acceleration that keeps the pixel inside, or, when none does, to the one that
keeps it least far out.

The whole acceleration is budgeted, the feedforward's included: following a target's
tight turn or hard start at once would tilt the camera away from it, and a follower that
lags a little with the target in view does better than one that loses it (measured:
docs/tracking.md). When the target is out of the image whatever the follower does, the
budget refuses nothing: there is nothing in view to keep, and catching up is what brings
it back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fan_core.control.servo import CameraMount
from fan_core.types import CameraIntrinsics, FloatArray, matrix_to_quat

GRAVITY = 9.81
_SAMPLES = 11  # acceleration scales tried per axis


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
    free at each edge (the target's centre stays inside). time_constant_s: the vehicle's
    velocity response."""

    intrinsics: CameraIntrinsics
    mount: CameraMount
    margin: float = 0.05
    time_constant_s: float = 0.4

    def violation(self, target_w: FloatArray, position: FloatArray, yaw: float,
                  accel_xy: FloatArray) -> float:
        """How far the target's pixel lies outside the margin box (as a fraction of the
        half-size; <= 0 inside), at the attitude that accelerates at `accel_xy`."""
        r_wb = attitude_for_acceleration(accel_xy, yaw)
        # On a stabilised gimbal the camera stays level within its travel: then the tilt
        # costs nothing (the budget only bites beyond the travel limits).
        rot = self.mount.rotation if self.mount.gimbal is None else \
            self.mount.rotation_in_body(matrix_to_quat(r_wb))
        r_wc = r_wb @ rot
        p_cam = r_wc.T @ (np.asarray(target_w, dtype=float) - position - r_wb @ self.mount.offset)
        if p_cam[2] <= 1e-6:
            return math.inf
        k = self.intrinsics
        u = k.fx * p_cam[0] / p_cam[2] + k.cx
        v = k.fy * p_cam[1] / p_cam[2] + k.cy
        hw, hh = 0.5 * k.width, 0.5 * k.height
        # Distance beyond each edge of the box shrunk by the margin, as a fraction of the
        # half-size: 0 on the box's edge, margin on the image's.
        du = abs(u - hw) / hw - (1.0 - self.margin)
        dv = abs(v - hh) / hh - (1.0 - self.margin)
        return float(max(du, dv))

    def limit(self, command_xy: FloatArray, velocity_xy: FloatArray, target_w: FloatArray,
              position: FloatArray, yaw: float) -> FloatArray:
        """The horizontal velocity command, scaled back along each heading axis so that
        the acceleration it causes keeps the target at `target_w` (world, 3-D) in view."""
        v = np.asarray(velocity_xy, dtype=float)
        command = np.asarray(command_xy, dtype=float)
        tau = self.time_constant_s
        target, pos = np.asarray(target_w, dtype=float), np.asarray(position, dtype=float)
        wanted = (command - v) / tau
        axes = (np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)]))
        accel = np.zeros(2)
        for axis in axes:
            part = float(wanted @ axis) * axis
            accel = accel + part * self._best_scale(target, pos, yaw, accel, part)
        return v + tau * accel

    def _best_scale(self, target: FloatArray, position: FloatArray, yaw: float,
                    base: FloatArray, part: FloatArray) -> float:
        """The largest s in [0, 1] keeping the target inside the margin box with the
        acceleration base + s part; if none does, the s that keeps it least far out, and 1
        when even that is out of the image (nothing to keep: catch up)."""
        if not part.any() or self.violation(target, position, yaw, base + part) <= 0.0:
            return 1.0  # the usual case: the whole acceleration keeps it in view
        scales = np.linspace(0.0, 1.0, _SAMPLES)
        worst = np.array([self.violation(target, position, yaw, base + s * part)
                          for s in scales])
        inside = np.flatnonzero(worst <= 0.0)
        if len(inside):
            return float(scales[inside[-1]])
        k = int(np.argmin(worst))
        if not math.isfinite(worst[k]) or self._outside_image(float(worst[k])):
            return 1.0
        return float(scales[k])

    def _outside_image(self, violation: float) -> bool:
        return violation >= self.margin
