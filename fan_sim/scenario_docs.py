"""The field tables of docs/scenarios.md, generated from the scenario and follower models.

    python -m fan_sim.scenario_docs           # rewrite the tables in docs/scenarios.md
    python -m fan_sim.scenario_docs --check   # exit 1 if they are out of date

Each table stands between `<!-- fields: ModelName -->` and `<!-- end fields -->`; the
text around the tables is written by hand. Types, defaults and the allowed values come
from the models' JSON schema (the bounds that validation enforces), the meanings from
the fields' descriptions, so the page cannot drift from the code
(tests/fan_sim/test_scenario_docs.py runs the check).
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from fan_core.config import PerceptionConfig, QuerySpec, ServoConfig, TrackingConfig
from fan_sim.paths import repo_root
from fan_sim.realism.config import (
    CameraFaultsSection,
    EstimatorSection,
    LatencySection,
    RealismSection,
)
from fan_sim.realism.ground import GroundSection, LightSection
from fan_sim.realism.wind import WindSection
from fan_sim.scenario import (
    BoxOccluder,
    BridgeOccluder,
    BurstsMotion,
    CameraSection,
    DistractorSpec,
    MountSection,
    PathMotion,
    ScenarioSection,
    StillMotion,
    TargetSpec,
    TreeOccluder,
    TubeOccluder,
    TunnelSpec,
    VehicleSection,
    WorldSection,
)

MODELS: dict[str, type[BaseModel]] = {m.__name__: m for m in (
    ScenarioSection, WorldSection, CameraSection, VehicleSection, TargetSpec, PathMotion,
    BurstsMotion, StillMotion, TunnelSpec, DistractorSpec, QuerySpec, PerceptionConfig,
    TrackingConfig, ServoConfig, GroundSection, LightSection, WindSection, MountSection,
    TreeOccluder, BridgeOccluder, BoxOccluder, TubeOccluder, RealismSection, LatencySection,
    CameraFaultsSection, EstimatorSection)}
BLOCK = re.compile(r"(<!-- fields: (\w+) -->\n)(.*?)(<!-- end fields -->)", re.DOTALL)
NAME_PATTERN = r"^[A-Za-z][A-Za-z0-9_-]*$"


def doc_path() -> Path:
    return repo_root() / "docs" / "scenarios.md"


def _num(value: float | int) -> str:
    if isinstance(value, int) or (float(value).is_integer() and abs(value) < 1e6):
        return str(int(value))
    return f"{value:g}"


def _bounds(schema: dict[str, Any]) -> str:
    lo, lo_open = schema.get("minimum"), schema.get("exclusiveMinimum")
    hi, hi_open = schema.get("maximum"), schema.get("exclusiveMaximum")
    if lo is not None and hi is not None:
        return f"{_num(lo)}..{_num(hi)}"
    parts = []
    if lo is not None:
        parts.append(f">= {_num(lo)}")
    elif lo_open is not None:
        parts.append(f"> {_num(lo_open)}")
    if hi is not None:
        parts.append(f"<= {_num(hi)}")
    elif hi_open is not None:
        parts.append(f"< {_num(hi_open)}")
    return ", ".join(parts)


def _count(schema: dict[str, Any]) -> str:
    lo, hi = schema.get("minItems"), schema.get("maxItems")
    if lo is not None and hi is not None:
        return f"{lo}..{hi} items"
    if lo is not None:
        return f">= {lo} items"
    return f"<= {hi} items" if hi is not None else ""


def describe(schema: dict[str, Any]) -> tuple[str, str]:
    """(type, allowed values) of a field's JSON schema, for a reader of TOML."""
    if "$ref" in schema:
        return "table", ""
    if "oneOf" in schema:
        tags = list(schema.get("discriminator", {}).get("mapping", {}))
        return "table", "`type` = " + " \\| ".join(f"`{t}`" for t in tags)
    if "anyOf" in schema:
        options = [describe(o) for o in schema["anyOf"] if o.get("type") != "null"]
        return " or ".join(t for t, _ in options), " or ".join(a for _, a in options if a)
    if "enum" in schema or "const" in schema:
        values = schema.get("enum", [schema.get("const")])
        return "string", " \\| ".join(f"`{v}`" for v in values)
    kind = schema.get("type")
    if kind in ("number", "integer"):
        return ("float" if kind == "number" else "int"), _bounds(schema)
    if kind == "boolean":
        return "bool", ""
    if kind == "string":
        if schema.get("format") == "path":
            return "path", ""
        if schema.get("pattern") == NAME_PATTERN:
            return "name", (f"a letter, then letters, digits, `_`, `-`; <= "
                            f"{schema.get('maxLength')} characters")
        return "string", "not empty" if schema.get("minLength") else ""
    if kind == "array":
        return _describe_array(schema)
    raise ValueError(f"scenario_docs: no rendering for the schema {schema}")


def _describe_array(schema: dict[str, Any]) -> tuple[str, str]:
    if "prefixItems" in schema:
        items = [describe(p) for p in schema["prefixItems"]]
        allowed = [a for _, a in items]
        if len(set(allowed)) == 1:
            text = f"each {allowed[0]}" if allowed[0] else ""
        else:
            text = "[" + ", ".join(a or "any" for a in allowed) + "]"
        return "[" + ", ".join(t for t, _ in items) + "]", text
    item = schema.get("items", {})
    if item.get("type") == "array" and "prefixItems" not in item and item.get(
            "minItems") == 2 and item.get("maxItems") == 3:
        point = "x, y: " + _bounds(item.get("items", {})) + "; z: see *Points*"
        if schema.get("minItems") == 2 and schema.get("maxItems") == 3:
            return "point", point
        return "list of points", f"{point}; {_count(schema)}"
    if item.get("type") == "number" and schema.get("minItems") == 2 and schema.get(
            "maxItems") == 3:
        return "point", "x, y: " + _bounds(item) + "; z: see *Points*"
    item_type, item_allowed = describe(item)
    kind = "list of tables" if item_type == "table" else f"list of {item_type}"
    parts = (f"each {item_allowed}" if item_allowed else "", _count(schema))
    return kind, "; ".join(p for p in parts if p)


def _default(name: str, prop: dict[str, Any], required: list[str]) -> str:
    if name in required:
        return "required"
    if "default" not in prop or prop["default"] is None:
        return "none"
    return f"`{_toml(prop['default'])}`"


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return _num(value) if isinstance(value, int) else repr(float(value))
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, str):
        return f'"{value}"'
    return str(value)


def table(model: type[BaseModel]) -> str:
    """The markdown table of one model's fields."""
    schema = model.model_json_schema()
    required = schema.get("required", [])
    rows = ["| field | type | allowed | default | meaning |", "|---|---|---|---|---|"]
    for name, prop in schema["properties"].items():
        info = model.model_fields[name]
        if info.exclude:
            continue
        kind, allowed = describe(prop)
        meaning = (info.description or "").replace("\n", " ")
        rows.append(f"| `{name}` | {kind} | {allowed} | {_default(name, prop, required)} | "
                    f"{meaning} |")
    return "\n".join(rows) + "\n"


def render(text: str) -> str:
    """`text` with every generated table rebuilt from its model."""
    def one(match: re.Match[str]) -> str:
        name = match.group(2)
        if name not in MODELS:
            raise ValueError(f"docs/scenarios.md names a model {name!r} that scenario_docs does "
                             f"not know; known: {sorted(MODELS)}")
        return match.group(1) + table(MODELS[name]) + match.group(4)

    return BLOCK.sub(one, text)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fan_sim.scenario_docs",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true",
                        help="exit 1 if docs/scenarios.md is out of date, change nothing")
    args = parser.parse_args(argv)
    path = doc_path()
    current = path.read_text(encoding="utf-8")
    wanted = render(current)
    if args.check:
        if wanted != current:
            print(f"{path} is out of date: run python -m fan_sim.scenario_docs", file=sys.stderr)
            return 1
        return 0
    if wanted != current:
        path.write_text(wanted, encoding="utf-8")
        print(f"rewrote the field tables of {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
