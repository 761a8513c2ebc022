"""fan_core.types: the command a vehicle flies along its plan."""

from __future__ import annotations

import numpy as np
import pytest

from fan_core.types import VelocityCommand

PLAN = np.array([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 2.0, -1.0]])


def _command(plan: np.ndarray | None = PLAN) -> VelocityCommand:
    return VelocityCommand(0.0, np.array([0.0, 0.0, 0.0]), plan=plan, plan_step_s=0.5)


@pytest.mark.parametrize(("elapsed", "expected"), [
    (-1.0, (0.0, 0.0, 0.0)),  # before it arrived: its own velocity
    (0.0, (0.0, 0.0, 0.0)),
    (0.25, (0.5, 0.0, 0.0)),  # halfway to the first knot
    (0.5, (1.0, 0.0, 0.0)),
    (0.75, (1.0, 0.5, 0.0)),
    (1.25, (0.5, 1.5, -0.5)),
    (1.5, (0.0, 2.0, -1.0)),  # the plan's end
    (9.0, (0.0, 2.0, -1.0)),  # after it: the last knot
])
def test_velocity_at_interpolates_the_plan(elapsed: float,
                                           expected: tuple[float, float, float]) -> None:
    assert _command().velocity_at(elapsed) == pytest.approx(expected)


@pytest.mark.parametrize("plan", [None, np.zeros((0, 3))])
def test_without_a_plan_the_velocity_holds(plan: np.ndarray | None) -> None:
    command = VelocityCommand(0.0, np.array([1.0, 2.0, 3.0]), plan=plan)
    assert command.velocity_at(3.0) == pytest.approx((1.0, 2.0, 3.0))
    assert command.plan_s == 0.0


def test_plan_s_is_the_plans_length() -> None:
    assert _command().plan_s == pytest.approx(1.5)
