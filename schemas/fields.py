"""Model-field introspection shared by the codec (layout 2's value order) and the schema export.

Kept apart from :mod:`schemas.codec` so that :mod:`schemas.registry` (which the codec's ``decode_any``
reads) can state the field order without importing the codec.
"""

from __future__ import annotations

import types
import typing
from typing import Any

from pydantic import BaseModel

__all__ = ["field_order", "nested_models"]


def _wire_fields(cls: type[BaseModel]) -> list[tuple[str, Any]]:
    """``(wire name, annotation)`` of every field of ``cls`` in declaration order: layout 2's order."""
    return [(fi.alias or name, fi.annotation) for name, fi in cls.model_fields.items()]


def field_order(cls: type[BaseModel]) -> list[str]:
    """The wire names of ``cls``'s fields in the order layout 2 writes their values."""
    return [wire for wire, _ in _wire_fields(cls)]


def _unwrap(tp: Any, metadata: list[Any]) -> tuple[Any, list[Any]]:
    """``Annotated[T, *m]`` -> ``(T, metadata + m)``."""
    while typing.get_origin(tp) is typing.Annotated:
        metadata = [*metadata, *tp.__metadata__]
        tp = tp.__origin__
    return tp, metadata


def _optional_of(tp: Any) -> Any:
    """``X`` for ``X | None``, else None."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1 and len(args) == 2:
            return rest[0]
    return None


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def nested_models(cls: type[BaseModel]) -> list[type[BaseModel]]:
    """``cls`` and every model class its fields contain (optional, in lists, in dicts), each once."""
    seen: list[type[BaseModel]] = []

    def visit(tp: Any) -> None:
        tp, _ = _unwrap(tp, [])
        if _is_model(tp):
            if tp not in seen:
                seen.append(tp)
                for _, sub in _wire_fields(tp):
                    visit(sub)
            return
        for arg in typing.get_args(tp):
            visit(arg)

    visit(cls)
    return seen
