"""Hydra schemas made from the physics dataclasses (one source for every default)."""

from __future__ import annotations

import dataclasses
import typing


def schema_from(physics_cls, name: str, doc: str, module: str, bases=(), extra=()):
    """A Hydra schema whose fields and defaults are those of a frozen physics
    dataclass (one source of truth for the defaults), plus ``extra`` fields
    (``(name, type, dataclasses.field(...))``)."""
    hints = typing.get_type_hints(physics_cls)
    fields = [(f.name, hints[f.name], dataclasses.field(default=f.default))
              for f in dataclasses.fields(physics_cls)]
    cls = dataclasses.make_dataclass(name, [*fields, *extra], bases=bases)
    cls.__doc__ = doc
    cls.__module__ = module
    return cls
