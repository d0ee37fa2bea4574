"""Typed pytree dataclasses without extra dependencies.

``@pytree_dataclass`` makes a frozen dataclass whose array fields are pytree leaves and
whose ``static_field()`` fields are part of the tree structure (hashable metadata such as
names or sizes). It is registered with ``jax.tree_util.register_dataclass``, so instances
pass through ``jit``, ``vmap`` and ``lax.scan``; ``.replace(**changes)`` returns a copy.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

import jax

T = TypeVar("T")


def static_field(**kwargs: Any) -> Any:
    """A dataclass field that is tree metadata (not a leaf): must be hashable."""
    metadata = dict(kwargs.pop("metadata", {}) or {})
    metadata["static"] = True
    return dataclasses.field(metadata=metadata, **kwargs)


def _replace(self: T, **changes: Any) -> T:
    return dataclasses.replace(self, **changes)


def pytree_dataclass(cls: type[T]) -> type[T]:
    """Decorator: a frozen dataclass registered as a JAX pytree."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)
    if not hasattr(cls, "replace"):
        cls.replace = _replace  # type: ignore[attr-defined]
    return cls


def fields_of(obj: Any) -> dict[str, Any]:
    """``{field name: value}`` of a dataclass instance, shallow (``dataclasses.asdict``
    without its recursion and deep copies): to build an extension of a pytree dataclass
    from an instance of its base."""
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
