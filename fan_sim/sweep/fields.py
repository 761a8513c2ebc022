"""Scenario fields by dotted path: `servo.kp`, `targets.car.motion.speed_mps`.

A path walks the scenario's dumped dict: a table's key, or in the lists of named objects
(`targets`, `tunnels`, `distractors`) the object's `name` (an index, `targets.0`, also
works). A step that does not exist raises `FieldPathError`, whose message lists what is
valid at that level, so a typo in a sweep file is answered with the keys to choose from.
"""

from __future__ import annotations

from typing import Any


class FieldPathError(KeyError):
    """A dotted path names no scenario field; str() says which step and what is valid."""

    def __str__(self) -> str:
        return str(self.args[0])


def _step(node: Any, key: str, done: str) -> tuple[Any, Any]:
    """(container, key) of `key` inside `node`; raises FieldPathError."""
    where = done or "the top level"
    if isinstance(node, dict):
        if key not in node:
            raise FieldPathError(f"no field {key!r} at {where}; valid: "
                                 f"{', '.join(sorted(node)) or '(none)'}")
        return node, key
    if isinstance(node, list):
        names = [item.get("name") for item in node if isinstance(item, dict)]
        if key in names:
            return node, names.index(key)
        if key.isdigit() and int(key) < len(node):
            return node, int(key)
        valid = ", ".join(str(n) for n in names if n) or "(the list is empty)"
        raise FieldPathError(f"no object named {key!r} in {where}; valid names: {valid}"
                             f"{f' or an index 0-{len(node) - 1}' if node else ''}")
    raise FieldPathError(f"{where} is a value ({node!r}), not a table: it has no field {key!r}")


def _resolve(data: dict[str, Any], path: str) -> tuple[Any, Any]:
    parts = path.split(".")
    if not path or any(not p for p in parts):
        raise FieldPathError(f"{path!r} is not a dotted field path (e.g. servo.kp)")
    node: Any = data
    done = ""
    for i, part in enumerate(parts):
        container, key = _step(node, part, done)
        done = f"{done}.{part}" if done else part
        if i == len(parts) - 1:
            return container, key
        node = container[key]
    raise AssertionError("unreachable")


def get_field(data: dict[str, Any], path: str) -> Any:
    container, key = _resolve(data, path)
    return container[key]


def set_field(data: dict[str, Any], path: str, value: Any) -> None:
    """Set the field at `path` in place (the caller validates the result)."""
    container, key = _resolve(data, path)
    existing = container[key]
    if isinstance(existing, (dict, list)) and not isinstance(value, type(existing)):
        raise FieldPathError(f"{path} is a table or list, not a value; address one of its "
                             f"fields (e.g. {path}.{_example_key(existing)})")
    container[key] = value


def _example_key(node: dict[str, Any] | list[Any]) -> str:
    if isinstance(node, dict):
        return next(iter(node), "field")
    return str(node[0].get("name", 0)) if node and isinstance(node[0], dict) else "0"
