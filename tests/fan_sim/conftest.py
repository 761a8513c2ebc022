"""Shared fixtures for the simulator tests."""

from __future__ import annotations

import pytest

from fan_sim.builders import scenario_from_targets, still_target
from fan_sim.scenario import Scenario


@pytest.fixture
def brick_scenario() -> Scenario:
    return scenario_from_targets([still_target("brick", "brick", [0.0, 0.0])])
