"""Shared fixtures for the simulator tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from fan_sim.builders import scenario_from_targets, still_target
from fan_sim.scenario import Scenario


@pytest.fixture
def brick_scenario() -> Scenario:
    return scenario_from_targets([still_target("brick", "brick", [0.0, 0.0])])


@pytest.fixture
def late_brick(tmp_path: Path) -> Path:
    """live_click with the brick's first push at 12 s instead of 6 s after arming, for the
    live follower against `fan sim`: on the wall clock its take-off and query encoding
    take a machine-dependent time, and a brick pushed before the reference frame is not
    where it was clicked."""
    text = (Path(__file__).parents[2] / "scenarios" / "live_click.toml").read_text()
    assert "first_s = 6.0" in text
    path = tmp_path / "live_click_late.toml"
    path.write_text(text.replace("first_s = 6.0", "first_s = 12.0"))
    return path
