"""Catch up: when the tilt budget would keep the follower behind, trade a moment out of
view for closing the gap.

The tilt budget (fan_core.control.view) is myopic: it bounds the acceleration that the
command causes now so that the target stays inside the image now. With the target at the
image's edge ahead of the vehicle (a target that pulled away, a fast one after a corner),
no acceleration towards it keeps it inside, the budget holds the vehicle at its present
speed, and a target faster than that drifts out anyway while the gap grows (measured: a
2.5 m/s drone at 3 m depth held 2-5 m behind for 3 s, then lost).

`outlook` rolls the servo out over the next `horizon_s` along the target's prediction,
the vehicle reaching each command with its velocity loop's lag, and counts for each step
whether the target would be inside the image at the attitude that step's acceleration
causes (`ViewBudget.violation`), and how far the vehicle is from it. The follower
(`Follower._view_limit`) rolls out twice, with the budget and without it, and releases the
budget when the free roll-out closes the gap (its mean distance a `gain` less), has the
target back inside the margin by the horizon's end, and keeps it out of the image for at
most `max_out_s` (what the prediction bridges: the tracker's re-detection looks where
the prediction says). Where neither roll-out has the target back in view by the
horizon's end (a target pulling away faster than the budget lets the vehicle follow, and
faster than a catch-up closes within the horizon), it is lost either way: the free one is
taken where it ends nearer the target by the same fraction. A release is kept for the
free roll-out's whole excursion (until the target is predicted back in view), so noise on
the pixel cannot flip the decision back and forth frame by frame; a release for a target
lost either way is kept for the whole horizon, through the coast after the loss, so the
loss of the fix does not stop the chase. The follower's bound is `[servo] catch_up_out_s`
less what a re-detection costs (measured: the interval after each frame the detector ran
on): the time without a fix is the time out of the image and then a re-detection, so a
slow detector (SAM, 1.7 s) never trades its target for a catch-up.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fan_core.control.servo import PlanLimit, Servo
from fan_core.control.view import ViewBudget
from fan_core.types import FloatArray


@dataclass(frozen=True)
class Outlook:
    """A roll-out's summary. error_m: mean horizontal distance vehicle-target over the
    horizon; first_m / last_m: that distance at its first and last step. out_s: time the
    target is out of the image. back_in_s: when (from the roll-out's start) the target is
    inside the margin box again for good; None if it is not by the horizon's end."""

    error_m: float
    first_m: float
    last_m: float
    out_s: float
    back_in_s: float | None


def outlook(servo: Servo, budget: ViewBudget, vehicle_xy: FloatArray, vehicle_velocity: FloatArray,
            z: float, yaw: float, command: FloatArray,
            targets: Sequence[tuple[FloatArray, FloatArray | None]], step_s: float,
            height_m: float, limit: PlanLimit | None) -> Outlook:
    """Roll the servo out from `command` (given now, the vehicle at `vehicle_xy` flying at
    `vehicle_velocity`, height `z`, heading `yaw`) along `targets` (the prediction every
    `step_s`: position, feedforward), with the plan's `limit` (the budget) or none."""
    run = servo.rollout(vehicle_xy, vehicle_velocity, command, targets, step_s, limit)
    n = len(targets)
    if n == 0:
        return Outlook(0.0, 0.0, 0.0, 0.0, 0.0)
    # Each step starts where the last ended; its acceleration is its change of velocity.
    starts = np.vstack([np.asarray(vehicle_xy, dtype=float)[:2], run.positions[:-1]])
    before = np.vstack([np.asarray(vehicle_velocity, dtype=float)[:2], run.velocities[:-1]])
    out, inside_since = 0.0, 0.0
    for i, (position, _) in enumerate(targets):
        target = np.array([position[0], position[1], height_m])
        violation = budget.violation(target, np.array([starts[i, 0], starts[i, 1], z]), yaw,
                                     (run.velocities[i] - before[i]) / step_s)
        if violation > budget.margin or not math.isfinite(violation):
            out += step_s
        if violation > 0.0 or not math.isfinite(violation):
            inside_since = (i + 1) * step_s
    aims = np.array([np.asarray(p, dtype=float)[:2] for p, _ in targets])
    distances = np.linalg.norm(aims - run.positions, axis=1)
    back_in = inside_since if inside_since < n * step_s else None
    return Outlook(float(distances.mean()), float(distances[0]), float(distances[-1]), out,
                   back_in)


def worth_release(held: Outlook, free: Outlook, gain: float, max_out_s: float) -> bool:
    """Release the budget for the free roll-out where the held one keeps the follower
    behind or loses the target anyway (an approach that the budget merely slows, closing
    the gap by `gain`, a fraction, over the horizon with the target back in view, is left
    to it) and the free one does better by that fraction of the held one's mean distance,
    ends with the target inside the margin, and loses the view for at most `max_out_s`,
    or no longer than the held roll-out would anyway. Where neither ends with the target
    inside, the free one is taken if it ends nearer by the fraction (and is nearer on
    the mean): the target is lost either way, and chased it is lost closer."""
    if max_out_s <= 0.0:
        return False
    if held.back_in_s is not None and held.last_m < (1.0 - gain) * held.first_m:
        return False
    if held.back_in_s is None and free.back_in_s is None:
        return free.last_m <= (1.0 - gain) * held.last_m and free.error_m < held.error_m
    if free.back_in_s is None or free.out_s > max(max_out_s, held.out_s):
        return False
    return free.error_m <= (1.0 - gain) * held.error_m
