"""Checks on configuration models: every number strict, finite and bounded.

fan_core.config.StrictModel promises that no field converts a string or a bool into a
number (pydantic's StrictFloat / StrictInt / StrictBool) and that every number has a
lower and an upper bound. These functions list the fields that break the promise, so a
test names them (a new field declared as a plain `float` shows up here).
"""

from __future__ import annotations

from collections.abc import Iterator
from types import UnionType
from typing import Annotated, Any, Union, get_args, get_origin

from annotated_types import Ge, Gt, Le, Lt
from pydantic import BaseModel, Strict
from pydantic.fields import FieldInfo

SCALARS = (float, int, bool)


def all_models(base: type[BaseModel]) -> list[type[BaseModel]]:
    """`base`'s subclasses, at any depth, in definition order."""
    found: list[type[BaseModel]] = []
    for sub in base.__subclasses__():
        found += [sub, *all_models(sub)]
    return list(dict.fromkeys(found))


def _leaves(annotation: Any, metadata: list[Any], where: str) -> Iterator[tuple[str, type,
                                                                               list[Any]]]:
    """(where, scalar type, constraints) of every number or bool inside an annotation."""
    if get_origin(annotation) is Annotated:
        base, *extra = get_args(annotation)
        more = [m for e in extra for m in (e.metadata if isinstance(e, FieldInfo) else [e])]
        yield from _leaves(base, metadata + more, where)
    elif annotation in SCALARS:
        yield where, annotation, metadata
    elif isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return  # checked as a model of its own
    elif get_origin(annotation) in (Union, UnionType):  # an optional field's constraints
        for arg in get_args(annotation):  # apply to the value inside
            yield from _leaves(arg, metadata, where)
    else:  # containers: the constraints on the items are the items' own
        for i, arg in enumerate(get_args(annotation)):
            if arg is not Ellipsis and not isinstance(arg, str):
                yield from _leaves(arg, [], f"{where}[{i}]")


def scalar_fields(model: type[BaseModel]) -> Iterator[tuple[str, type, list[Any]]]:
    for name, info in model.model_fields.items():
        yield from _leaves(info.annotation, list(info.metadata), f"{model.__name__}.{name}")


def lax_scalars(model: type[BaseModel]) -> list[str]:
    """Fields (or items of fields) holding a number or bool that is not strict."""
    return [where for where, _, meta in scalar_fields(model)
            if not any(isinstance(m, Strict) and m.strict for m in meta)]


def unbounded_numbers(model: type[BaseModel]) -> list[str]:
    """Numeric fields (or items) without both a lower and an upper bound."""
    out = []
    for where, kind, meta in scalar_fields(model):
        if kind is bool:
            continue
        low = any(isinstance(m, (Ge, Gt)) for m in meta)
        high = any(isinstance(m, (Le, Lt)) for m in meta)
        if not (low and high):
            out.append(where)
    return out
