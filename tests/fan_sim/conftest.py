"""Shared fixtures for the simulator tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from fan_sim.builders import scenario_from_targets, still_target
from fan_sim.scenario import Scenario
from fan_testing.live import late_brick_scenario


@pytest.fixture
def brick_scenario() -> Scenario:
    return scenario_from_targets([still_target("brick", "brick", [0.0, 0.0])])


@pytest.fixture
def late_brick(tmp_path: Path) -> Path:
    """live_click with the brick's first push at 12 s (fan_testing.live)."""
    return late_brick_scenario(tmp_path)
