"""docs/scenarios.md documents every follower field as fan_core/config.py defines it."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from fan_core.config import PerceptionConfig, ServoConfig, TrackingConfig

ROOT = Path(__file__).resolve().parents[2]


def _generator():
    spec = importlib.util.spec_from_file_location("follower_fields",
                                                  ROOT / "docs" / "follower_fields.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_follower_field_tables_are_up_to_date():
    gen = _generator()
    text = (ROOT / "docs" / "scenarios.md").read_text()
    assert gen.updated(text) == text, "run: python docs/follower_fields.py"


def test_every_follower_field_has_a_description():
    for model in (PerceptionConfig, TrackingConfig, ServoConfig):
        missing = [k for k, f in model.model_fields.items() if not f.description]
        assert not missing, f"{model.__name__}: no description for {missing}"


def test_tracking_settings_are_not_in_pixels():
    """Issue #10: a camera change must not silently retune tracking."""
    assert not [k for k in TrackingConfig.model_fields if k.endswith("_px")
                or "_px_" in k]
