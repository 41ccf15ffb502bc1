"""The composed config as typed objects, made and checked once.

:func:`typed_config` turns a composed config (Hydra's DictConfig, or the plain
dict of one saved in a run directory) into a :class:`cpsmc.config.compose.Config`
whose groups are instances of their own schemas: ``plant`` of its backend's
``Config``, ``controller`` of its registered class's schema
(:func:`cpsmc.config.compose.controller_schema`), ``scenario`` of its
scenario's, ``hal`` of its cart's ``Config``; ``metrics``, ``log``, ``live``,
``sweep``, ``objective`` and ``montecarlo`` of theirs. On the way it refuses,
in one line naming the key, a key no schema declares (``+plant.typo=1`` gets
past Hydra), a key the schema declares that the config lacks (Hydra's
``~key``), a group left without an option (``~controller``) and a section
that is no mapping (``objective: null`` in a saved file).

Past this point code reads attributes (``config.hal.name``,
``config.plant.dt``); :func:`cpsmc.config.build.build` checks the values. Lists
stay lists (``x0``, ``controller.c``, ``montecarlo.controllers``); a
scenario's ``events`` stay the mappings a user wrote, each made into a typed
event by :func:`cpsmc.core.scenarios.make_event` when the scenario is built.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any

from omegaconf import DictConfig, OmegaConf

from cpsmc.common.errors import ConfigError

#: The config groups whose schema depends on the option chosen, and the key
#: that names the option.
GROUP_SELECTORS = {"plant": "backend", "controller": "name", "scenario": "name", "hal": "name"}


def to_dict(cfg) -> dict:
    """A composed config (DictConfig, dict, or typed by :func:`typed_config`)
    as a plain, resolved dict (of a typed composition: the same mapping, in the
    same order, as of the composition itself)."""
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return dataclasses.asdict(cfg)
    return dict(cfg)


def deleted(key: str) -> str:
    """The one line for a key the schema declares that the config lacks."""
    return f"{key}: missing (deleted with ~{key}?); the run needs it"


def group_schema(group: str, node) -> type:
    """The schema of config group ``group`` for its chosen option ``node``
    (the group's mapping), or a one-line :class:`ConfigError`."""
    from cpsmc.config import compose as schemas
    from cpsmc.config.explain import no_option_chosen
    from cpsmc.controllers import CONTROLLERS

    if not isinstance(node, dict):  # the schema's ??? left by ~group
        raise ConfigError(no_option_chosen(group))
    selector = GROUP_SELECTORS[group]
    chosen = node.get(selector)
    if group == "controller":
        if chosen in CONTROLLERS:
            return schemas.controller_schema(chosen)
        options: dict = {name: None for name in CONTROLLERS.names()}
    else:
        options = {"plant": schemas.plant_schemas, "scenario": lambda: schemas.SCENARIO_SCHEMAS,
                   "hal": schemas.cart_schemas}[group]()
        if options.get(chosen) is not None:
            return options[chosen]
    raise ConfigError(f"{group}.{selector}: must be one of {sorted(options)}, got {chosen!r}")


def _alternatives(hint) -> tuple:
    """The types ``hint`` allows: X of ``Optional[X]`` or ``X | None``, or ``hint`` itself."""
    return typing.get_args(hint) if typing.get_origin(hint) in (typing.Union, types.UnionType) else (hint,)


def _dataclass_in(hint):
    """The dataclass ``hint`` names, directly or as ``Optional[X]``/``X | None``; else None."""
    return next((c for c in _alternatives(hint) if isinstance(c, type) and dataclasses.is_dataclass(c)), None)


def _container_item_dataclass(hint, origin: type):
    """The dataclass X of ``List[X]`` (``origin`` list) or of ``Dict[str, X]``
    (``origin`` dict), ``Optional`` of either too; else None."""
    for alternative in _alternatives(hint):
        if typing.get_origin(alternative) is origin and typing.get_args(alternative):
            return _dataclass_in(typing.get_args(alternative)[-1])
    return None


def _hint(schema, field: dataclasses.Field):
    """``field``'s annotation, resolved (postponed annotations are strings,
    and ``List["X"]`` holds a forward reference); None where it does not
    resolve (then it names no dataclass). Read only where a value needs it:
    annotations are costly to read."""
    if isinstance(field.type, type):
        return field.type
    try:
        return typing.get_type_hints(schema).get(field.name)
    except Exception:
        return None


def _typed_value(prefix: str, value, schema, field: dataclasses.Field):
    """The value of ``field`` of ``schema`` (under key ``prefix``) typed, as
    OmegaConf types a structured config: a mapping for a dataclass field (its
    default factory's, or its annotation's, ``Optional[X]`` too) becomes that
    dataclass, so does each mapping of a ``List[X]`` or ``Dict[str, X]``; a
    field whose default is a section takes only a mapping (or null where its
    annotation allows None); anything else is kept as it is."""
    factory = field.default_factory
    made = factory() if factory is not dataclasses.MISSING else None
    if dataclasses.is_dataclass(made):  # a section with defaults: there, as a mapping
        if isinstance(value, dict):
            return typed_section(prefix, value, type(made))
        if value is None and type(None) in _alternatives(_hint(schema, field)):
            return None
        raise ConfigError(f"{prefix}: must be a mapping of its keys, got {value!r}")
    if isinstance(value, dict):
        hint = _hint(schema, field)
        nested = _dataclass_in(hint)
        if nested is not None:
            return typed_section(prefix, value, nested)
        item = _container_item_dataclass(hint, dict)
        if item is not None:
            return {k: typed_section(f"{prefix}.{k}", v, item) if isinstance(v, dict) else v for k, v in value.items()}
        return value
    if isinstance(value, list) and any(isinstance(item, dict) for item in value):
        item = _container_item_dataclass(_hint(schema, field), list)
        if item is not None:
            return [typed_section(f"{prefix}[{i}]", v, item) if isinstance(v, dict) else v for i, v in enumerate(value)]
    return value


def typed_section(prefix: str, node: dict, schema: type) -> Any:
    """``node`` as an instance of the dataclass ``schema``, nested sections
    too; refuses, naming the key under ``prefix``, a key ``schema`` does not
    declare and one it declares that ``node`` lacks."""
    fields = dataclasses.fields(schema)
    names = [f.name for f in fields]
    for key in names:  # (Hydra's ``~key`` deletes a key the schema declares)
        if key not in node:
            raise ConfigError(deleted(f"{prefix}.{key}"))
    for key in node:
        if key not in names:
            raise ConfigError(f"{prefix}.{key}: unknown key")
    return schema(**{f.name: _typed_value(f"{prefix}.{f.name}", node[f.name], schema, f) for f in fields})


def typed_group(name: str, node) -> Any:
    """Config group ``name``'s mapping ``node`` as an instance of its chosen option's schema."""
    return typed_section(name, node, group_schema(name, node))


def typed_config(cfg) -> Any:
    """The composed config ``cfg`` (DictConfig or plain dict; resolved here)
    as a :class:`cpsmc.config.compose.Config` of typed sections; Hydra's own
    ``hydra`` node, if there, is left out. A typed config is returned as it is."""
    from cpsmc.config.compose import Config

    if isinstance(cfg, Config):
        return cfg

    plain = {key: value for key, value in to_dict(cfg).items() if key != "hydra"}
    fields = {f.name for f in dataclasses.fields(Config)}
    for key in plain:
        if key not in fields:
            raise ConfigError(f"{key}: unknown key")
    for key in sorted(fields - set(plain) - {"montecarlo", "experiment_name"}):  # (those two may be absent: null)
        raise ConfigError(deleted(key))
    values = {key: typed_group(key, plain[key]) for key in GROUP_SELECTORS}
    hints = typing.get_type_hints(Config)
    for field in dataclasses.fields(Config):
        if field.name in values:
            continue
        value = plain.get(field.name)
        if value is not None and not isinstance(value, dict) and _dataclass_in(hints[field.name]) is not None:
            raise ConfigError(f"{field.name}: must be a mapping of its keys, got {value!r}")  # (montecarlo: 3)
        values[field.name] = _typed_value(field.name, value, Config, field)
    return Config(**values)


__all__ = ["GROUP_SELECTORS", "deleted", "group_schema", "typed_group", "typed_section", "to_dict",
           "typed_config"]
