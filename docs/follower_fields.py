"""Writes the follower-field tables of docs/scenarios.md from fan_core/config.py.

    python docs/follower_fields.py          # rewrite the tables in docs/scenarios.md
    python docs/follower_fields.py --check  # exit 1 when they are out of date

The tables ("#### `[perception]`", "#### `[tracking]`", "#### `[servo]`" under
"### Follower fields, one by one") list every field of PerceptionConfig, TrackingConfig
and ServoConfig with its type, default and `description=`; tests/fan_core/test_config_docs.py
runs the check.
"""

from __future__ import annotations

import argparse
import sys
import typing
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from pydantic import BaseModel  # noqa: E402
from pydantic.fields import FieldInfo  # noqa: E402

from fan_core.config import PerceptionConfig, ServoConfig, TrackingConfig  # noqa: E402

DOC = Path(__file__).resolve().parent / "scenarios.md"
SECTIONS: tuple[tuple[str, type[BaseModel]], ...] = (
    ("perception", PerceptionConfig), ("tracking", TrackingConfig), ("servo", ServoConfig))
_START = "#### `[perception]`"


def _type_name(annotation: Any) -> str:
    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        return f"one of {list(typing.get_args(annotation))}"
    if origin is tuple:
        return "list of tables"
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if args and len(args) < len(typing.get_args(annotation)):  # X | None
        return f"{' or '.join(_type_name(a) for a in args)} or None"
    return getattr(annotation, "__name__", str(annotation))


def _default(field: FieldInfo) -> str:
    value = field.default
    if value is None:
        return "none"
    if value == ():
        return "`[]`"
    return f"`{value}`"


def table(name: str, model: type[BaseModel]) -> str:
    rows = [f"#### `[{name}]`", "", "| field | type | default | meaning |", "|---|---|---|---|"]
    for key, field in model.model_fields.items():
        rows.append(f"| `{key}` | {_type_name(field.annotation)} | {_default(field)} | "
                    f"{field.description or ''} |")
    return "\n".join(rows)


def render() -> str:
    return "\n\n".join(table(name, model) for name, model in SECTIONS) + "\n"


def updated(text: str) -> str:
    """`text` (docs/scenarios.md) with the tables replaced: from the perception table's
    heading to the next heading of level 3 or above, or the end."""
    start = text.index(_START)
    rest = text[start:]
    ends = [i for i in (rest.find("\n## "), rest.find("\n### ")) if i >= 0]
    end = start + (min(ends) + 1 if ends else len(rest))
    tail = text[end:]
    return text[:start] + render() + ("\n" + tail if tail else "")


def main() -> int:
    ap = argparse.ArgumentParser(description="the follower-field tables of docs/scenarios.md")
    ap.add_argument("--check", action="store_true", help="exit 1 when the tables are stale")
    args = ap.parse_args()
    text = DOC.read_text()
    new = updated(text)
    if args.check:
        if new != text:
            print(f"{DOC}: the follower-field tables are out of date; run "
                  f"python docs/follower_fields.py", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
