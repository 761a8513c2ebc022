"""fan_core.vehicle.base.check_command: what every adapter refuses before a command can
replace its last valid setpoint."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_core.types import VelocityCommand
from fan_core.vehicle.base import MAX_PLAN_S, VehicleError, check_command


def _planned(plan: object, step: float = 0.1) -> VelocityCommand:
    return VelocityCommand(0.0, np.zeros(3), plan=plan, plan_step_s=step)  # type: ignore[arg-type]


@pytest.mark.parametrize(("command", "field"), [
    (_planned(np.array([[0.0, 0.0, 0.0], [0.0, math.nan, 0.0]])), r"plan\[1\]\[1\]"),
    (_planned(np.array([[math.inf, 0.0, 0.0]])), r"plan\[0\]\[0\]"),
    (_planned(np.zeros((4, 2))), r"plan must be \(n, 3\).*shape \(4, 2\)"),
    (_planned(np.zeros(3)), r"plan must be \(n, 3\)"),
    (_planned([["a", 0, 0]]), r"plan must be \(n, 3\)"),
    (_planned(np.zeros((3, 3)), step=0.0), "plan_step_s"),
    (_planned(np.zeros((3, 3)), step=math.nan), "plan_step_s"),
    (_planned(np.zeros((int(MAX_PLAN_S / 0.1) + 1, 3))), "at most"),
])
def test_bad_plans_are_refused_naming_the_field(command: VelocityCommand, field: str) -> None:
    with pytest.raises(VehicleError, match=field):
        check_command(command)


def test_a_plan_up_to_the_limit_passes() -> None:
    check_command(_planned(np.ones((int(round(MAX_PLAN_S / 0.1)), 3))))
