"""Catch up: the roll-outs with and without the tilt budget, and when to release it."""

from __future__ import annotations

import numpy as np
import pytest

from fan_core.config import ServoConfig
from fan_core.control.catch_up import Outlook, outlook, worth_release
from fan_core.control.servo import CameraMount, Servo
from fan_core.control.view import ViewBudget
from fan_core.types import CameraIntrinsics

Z, YAW, STEP = 4.0, 0.0, 0.1  # 4 m up, facing east: image top = east


def _rollouts(gap: float, target_speed: float, vehicle_speed: float,
              width: int = 320, height: int = 240) -> tuple[Outlook, Outlook]:
    """A target `gap` m east of the vehicle (towards the image's top), both flying east:
    the roll-outs over 2 s with the budget (held) and without (free)."""
    k = CameraIntrinsics.from_fovy(60.0, width, height)
    budget = ViewBudget(k, CameraMount.downward(), 0.05, 0.4)
    servo = Servo(ServoConfig(kp=1.5, max_speed_mps=4.0))
    here, velocity = np.zeros(2), np.array([vehicle_speed, 0.0])
    v = np.array([target_speed, 0.0])
    targets = [(np.array([gap + target_speed * STEP * i, 0.0]), v) for i in range(1, 21)]
    command = 1.5 * (targets[0][0] - here) + v
    held = budget.limit(command, velocity, np.array([gap, 0.0, 0.0]), np.array([0, 0, Z]), YAW)

    def limit(c: np.ndarray, h: np.ndarray, vel: np.ndarray, t: np.ndarray) -> np.ndarray:
        return budget.limit(c, vel, np.array([t[0], t[1], 0.0]), np.array([h[0], h[1], Z]), YAW)
    return (outlook(servo, budget, here, velocity, Z, YAW, held, targets, STEP, 0.0, limit),
            outlook(servo, budget, here, velocity, Z, YAW, command, targets, STEP, 0.0, None))


def test_a_target_pulling_away_at_the_edge_is_lost_held_and_caught_up_free():
    """2.5 m/s, 1.8 m ahead (0.78 of the half-height), the vehicle at 1.5 m/s: held by
    the budget it falls behind and the target drifts out anyway; free, the gap closes
    with the target out of the image for half a second."""
    held, free = _rollouts(1.8, 2.5, 1.5)
    assert held.back_in_s is None and held.out_s > 1.5
    assert held.error_m > 1.9 and held.last_m > 1.4
    assert free.last_m < 0.1 and free.error_m < 0.5 * held.error_m
    assert 0.0 < free.out_s <= 0.6 and free.back_in_s is not None and free.back_in_s <= 0.8
    assert worth_release(held, free, gain=0.2, max_out_s=0.8)
    # Held, it is out longer than that anyway: a tighter bound releases all the same.
    assert worth_release(held, free, gain=0.2, max_out_s=0.3)


def test_a_target_escaping_either_way_is_chased_free():
    """3.8 m/s, 1.8 m ahead, the vehicle at rest and clamped at 4 m/s: no roll-out has
    the target back inside within the 2 s. Held, the vehicle is kept near rest while the
    target leaves (the gap 1.8 -> 4 m); free, it ends under 2 m behind. Both lose it:
    the free one loses it nearer, and is taken."""
    held, free = _rollouts(1.8, 3.8, 0.0)
    assert held.back_in_s is None and free.back_in_s is None
    assert held.last_m > 3.9 and free.last_m < 2.0 and free.error_m < 0.6 * held.error_m
    assert worth_release(held, free, gain=0.2, max_out_s=0.8)


def test_an_approach_the_budget_only_slows_is_left_to_it():
    """A target at rest 1.8 m ahead: the budget's approach keeps it in view and closes
    the gap (1.8 -> 0.2 m in 2 s); the free one is faster but loses the view."""
    held, free = _rollouts(1.8, 0.0, 0.0)
    assert held.out_s == 0.0 and held.last_m < 0.3
    assert free.out_s > 0.0 and free.error_m < held.error_m
    assert not worth_release(held, free, gain=0.2, max_out_s=0.8)


def test_a_target_in_plain_view_gives_the_same_roll_out_both_ways():
    held, free = _rollouts(0.5, 2.0, 2.0)
    assert held == free and held.out_s == 0.0 and held.back_in_s == 0.0
    assert not worth_release(held, free, gain=0.2, max_out_s=0.8)


@pytest.mark.parametrize("width,height", [(320, 240), (640, 480), (1280, 960)])
def test_the_roll_outs_do_not_depend_on_the_resolution(width, height):
    ref = _rollouts(2.0, 2.0, 2.0)
    got = _rollouts(2.0, 2.0, 2.0, width, height)
    for a, b in zip(ref, got, strict=True):
        assert a.error_m == pytest.approx(b.error_m, abs=0.05)
        assert a.out_s == pytest.approx(b.out_s, abs=STEP + 1e-9)


@pytest.mark.parametrize("held,free,released", [
    # held keeps it in view and closes the gap: left to the budget
    (Outlook(1.0, 1.5, 0.5, 0.0, 0.0), Outlook(0.5, 1.5, 0.0, 0.3, 0.4), False),
    # held falls behind, free catches up within the bound
    (Outlook(1.5, 1.5, 1.5, 0.0, 0.0), Outlook(0.8, 1.5, 0.1, 0.5, 0.6), True),
    # free does not bring it back by the horizon's end
    (Outlook(1.5, 1.5, 1.5, 0.0, 0.0), Outlook(0.8, 1.5, 0.1, 0.5, None), False),
    # free out of view longer than the bound
    (Outlook(1.5, 1.5, 1.5, 0.0, 0.0), Outlook(0.8, 1.5, 0.1, 1.2, 1.3), False),
    # ... unless held loses it for longer anyway
    (Outlook(2.0, 1.5, 1.8, 1.5, None), Outlook(0.8, 1.5, 0.1, 1.2, 1.3), True),
    # held loses it, free brings it back nearer at the end, but the mean only 12 % less:
    # left to the budget (taken, a car's releases before its 1 m corners lost it)
    (Outlook(4.04, 3.47, 4.59, 0.7, None), Outlook(3.56, 3.46, 3.43, 0.8, 0.9), False),
    # both lose it: free ends nearer by the gain
    (Outlook(3.0, 2.5, 4.0, 1.0, None), Outlook(2.5, 2.5, 2.8, 1.0, None), True),
    # ... or not
    (Outlook(3.0, 2.5, 3.2, 1.0, None), Outlook(2.5, 2.5, 2.8, 1.0, None), False),
    # free not better by the gain
    (Outlook(1.5, 1.5, 1.5, 0.0, 0.0), Outlook(1.3, 1.5, 0.9, 0.3, 0.4), False),
])
def test_when_the_budget_is_released(held, free, released):
    assert worth_release(held, free, gain=0.2, max_out_s=0.8) is released
