"""docs/scenarios.md documents every scenario field with the bounds validation enforces:
its field tables are generated from the models and must be up to date."""

from __future__ import annotations

import re

from fan_core.config import StrictModel
from fan_sim import scenario_docs
from fan_sim.scenario import Scenario
from fan_testing.models import all_models


def test_the_field_tables_are_up_to_date() -> None:
    text = scenario_docs.doc_path().read_text(encoding="utf-8")
    assert scenario_docs.render(text) == text, (
        "docs/scenarios.md is out of date: run python -m fan_sim.scenario_docs")
    assert scenario_docs.main(["--check"]) == 0


def test_every_section_has_a_table_with_every_field() -> None:
    text = scenario_docs.doc_path().read_text(encoding="utf-8")
    blocks = {m.group(2): m.group(3) for m in scenario_docs.BLOCK.finditer(text)}
    documented = set(blocks)
    # Every model a scenario file can hold (Scenario itself is the file's top level).
    models = {m.__name__ for m in all_models(StrictModel) if m.__module__ in (
        "fan_sim.scenario", "fan_core.config") and not m.__name__.startswith("_")
    } - {"Scenario", "FollowerConfig"}  # private bases hold shared fields, documented per type
    assert models <= documented, f"no table for {sorted(models - documented)}"
    for name, block in blocks.items():
        model = scenario_docs.MODELS[name]
        rows = re.findall(r"^\| `(\w+)` \|", block, re.MULTILINE)
        assert rows == [f for f, info in model.model_fields.items() if not info.exclude]
        assert all(model.model_fields[f].description for f in rows), name
    assert set(Scenario.model_fields) - {"source"} == {
        "scenario", "world", "camera", "vehicle", "targets", "tunnels", "distractors",
        "occluders", "expect",
        "perception", "tracking", "servo", "realism"}


def test_bounds_are_rendered_from_the_schema() -> None:
    assert scenario_docs.describe({"type": "number", "minimum": 1.0, "maximum": 250.0}) == (
        "float", "1..250")
    assert scenario_docs.describe({"type": "number", "exclusiveMinimum": 0.0,
                                   "maximum": 20.0}) == ("float", "> 0, <= 20")
    assert scenario_docs.describe({"type": "integer", "minimum": 0}) == ("int", ">= 0")
    assert scenario_docs.describe({"anyOf": [{"type": "number", "minimum": 0.0,
                                              "maximum": 100.0}, {"type": "null"}]}) == (
        "float", "0..100")
