"""Registered dataclass pytrees: dynamic fields are leaves, `static_field()`s are not."""
from __future__ import annotations

import dataclasses

import jax


def static_field(**kwargs):
    return dataclasses.field(metadata={"static": True}, **kwargs)


def pytree(cls):
    """Decorator: a frozen dataclass registered as a pytree.

    Fields marked with `static_field()` become part of the tree structure (hashable,
    compile-time configuration); every other field is a traced leaf.
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)
    cls.replace = lambda self, **kw: dataclasses.replace(self, **kw)
    return cls
