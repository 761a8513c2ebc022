"""The follower's configuration models: strict (no string or bool turned into a number),
finite, bounded, immutable, and closed to unknown fields."""

from __future__ import annotations

import math
from typing import Any

import pytest
from pydantic import BaseModel, Field, StrictFloat, ValidationError

from fan_core.config import (
    FollowerConfig,
    PerceptionConfig,
    QuerySpec,
    ServoConfig,
    StrictModel,
    TrackingConfig,
)
from fan_testing.models import all_models, lax_scalars, unbounded_numbers

CORE_MODELS = [QuerySpec, PerceptionConfig, TrackingConfig, ServoConfig, FollowerConfig]


def test_every_model_shares_the_strict_base() -> None:
    assert set(CORE_MODELS) <= set(all_models(StrictModel))
    for model in CORE_MODELS:
        cfg = model.model_config
        assert cfg.get("extra") == "forbid" and cfg.get("frozen") is True
        assert cfg.get("allow_inf_nan") is False


@pytest.mark.parametrize("model", CORE_MODELS, ids=lambda m: m.__name__)
def test_every_number_is_strict_and_bounded(model: type[BaseModel]) -> None:
    assert lax_scalars(model) == []
    assert unbounded_numbers(model) == []


def test_the_checks_find_a_lax_or_unbounded_field() -> None:
    class Loose(BaseModel):
        gain: float = 1.0
        count: int = Field(1, ge=0)
        rate: StrictFloat = Field(1.0, gt=0.0, le=10.0)
        pair: tuple[float, StrictFloat] = (0.0, 0.0)

    assert lax_scalars(Loose) == ["Loose.gain", "Loose.count", "Loose.pair[0]"]
    assert unbounded_numbers(Loose) == ["Loose.gain", "Loose.count", "Loose.pair[0]",
                                        "Loose.pair[1]"]


@pytest.mark.parametrize(("model", "field", "value", "error"), [
    (ServoConfig, "kp", "1.5", "float_type"),
    (ServoConfig, "kp", True, "float_type"),
    (ServoConfig, "kp", math.nan, "finite_number"),
    (ServoConfig, "max_speed_mps", math.inf, "finite_number"),
    (ServoConfig, "kp", 1e300, "less_than_equal"),
    (ServoConfig, "kp", -0.1, "greater_than_equal"),
    (TrackingConfig, "gate_scale", math.inf, "finite_number"),
    (TrackingConfig, "gate_scale", 0.0, "greater_than"),
    (TrackingConfig, "tau", 5.0, "int_type"),
    (TrackingConfig, "tau", "5", "int_type"),
    (TrackingConfig, "tau", True, "int_type"),
    (PerceptionConfig, "refine_masks", "yes", "bool_type"),
    (PerceptionConfig, "refine_masks", 1, "bool_type"),
    (PerceptionConfig, "stride", 0, "greater_than_equal"),
    (PerceptionConfig, "alpha", 1.5, "less_than_equal"),
])
def test_bad_values_are_refused(model: type[BaseModel], field: str, value: Any,
                                error: str) -> None:
    with pytest.raises(ValidationError) as info:
        model.model_validate({field: value})
    assert [(e["loc"], e["type"]) for e in info.value.errors()] == [((field,), error)]


def test_ints_fill_floats_and_lists_fill_tuples() -> None:
    servo = ServoConfig.model_validate({"kp": 2, "max_speed_mps": 3})
    assert servo.kp == 2.0 and isinstance(servo.kp, float)
    q = QuerySpec.model_validate({"label": "car", "kind": "box", "box": [1, 2, 30, 40]})
    assert q.box == (1.0, 2.0, 30.0, 40.0)


@pytest.mark.parametrize(("spec", "problem"), [
    ({"kind": "click", "pixel": [math.nan, 3.0]}, "finite number"),
    ({"kind": "click", "pixel": [-1.0, 3.0]}, "greater than or equal to 0"),
    ({"kind": "click", "pixel": ["10", 3.0]}, "valid number"),
])
def test_bad_queries_are_refused(spec: dict[str, Any], problem: str) -> None:
    with pytest.raises(ValidationError, match=problem):
        QuerySpec.model_validate({"label": "car", **spec})


def test_unknown_fields_and_changes_are_refused() -> None:
    with pytest.raises(ValidationError, match="extra"):
        ServoConfig.model_validate({"kpp": 1.0})
    servo = ServoConfig()
    with pytest.raises(ValidationError, match="frozen"):
        servo.kp = 2.0  # type: ignore[misc]


def test_tracking_settings_are_not_in_pixels() -> None:
    """Issue #10: a camera change must not silently retune tracking (docs/tracking.md)."""
    from fan_core.config import TrackingConfig

    assert not [k for k in TrackingConfig.model_fields if k.endswith("_px") or "_px_" in k]
