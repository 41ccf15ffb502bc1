"""The documentation site's generated pages, as an MkDocs hook (``mkdocs.yml``: ``hooks``).

Two markers in ``docs/`` are replaced when the site is built, so these pages
cannot drift from the code:

==================================  ==========================================
marker                              replaced by
==================================  ==========================================
``<!-- cpsmc:configuration -->``    every key of every config group, with its
                                    type and default, from the schemas
                                    (:mod:`cpsmc.config.compose`)
``<!-- cpsmc:layers -->``           each layer's folder and the paragraph its
                                    ``__init__.py`` docstring says it owns
==================================  ==========================================

A schema that cannot be read, or a layer without its docstring, fails the
build (``mkdocs build --strict`` in ``.ci/run``); tests/test_layers.py holds
:data:`LAYER_ORDER` to the layers' ranks.
"""

from __future__ import annotations

import ast
import dataclasses
import re
import typing

from cpsmc.common.resources import PACKAGE

CONFIGURATION = "<!-- cpsmc:configuration -->"
LAYERS = "<!-- cpsmc:layers -->"

#: The layers, bottom first: the order imports point (tests/test_layers.py holds it).
LAYER_ORDER = ("common", "numerics", "core", "controllers", "plants", "hal", "hal/can", "engine", "io",
               "config", "analysis", "studies", "app", "gym", "tools")


def _type_name(tp) -> str:
    if isinstance(tp, str):
        return tp
    origin = typing.get_origin(tp)
    if origin is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return " \\| ".join(_type_name(a) for a in args) + " \\| null"
    if origin in (list, typing.List):
        return f"list of {_type_name(typing.get_args(tp)[0])}" if typing.get_args(tp) else "list"
    return getattr(tp, "__name__", str(tp)).replace("typing.", "")


def _default(field: dataclasses.Field) -> str:
    from omegaconf import MISSING

    if field.default is not dataclasses.MISSING:
        value = field.default
    elif field.default_factory is not dataclasses.MISSING:
        value = field.default_factory()
    else:
        return "required"
    if value is MISSING or value == "???":
        return "required"
    if dataclasses.is_dataclass(value):
        return ""
    if value is None:
        return "null"
    text = str(value).lower() if isinstance(value, bool) else str(value)  # as one writes it in YAML
    return f"`{text}`".replace("|", "\\|")


def _unwrap(tp):
    """A dataclass behind Optional[...], else tp."""
    if typing.get_origin(tp) is typing.Union:
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(inner) == 1 and dataclasses.is_dataclass(inner[0]):
            return inner[0]
    return tp


def plain(text: str) -> str:
    """A docstring's Sphinx roles (:mod:`x`) as Markdown code, its lines joined."""
    return re.sub(r":(?:mod|func|class|data|meth|attr):`~?([^`]+)`", r"`\1`", " ".join(text.split()))


def schema_rows(schema, prefix: str = "") -> list[str]:
    """Markdown table rows (key, type, default) of a schema dataclass, nested
    dataclasses flattened into dotted keys."""
    rows = []
    hints = typing.get_type_hints(schema)
    for field in dataclasses.fields(schema):
        tp = _unwrap(hints.get(field.name, field.type))
        key = f"{prefix}{field.name}"
        if dataclasses.is_dataclass(tp):
            rows.extend(schema_rows(tp, key + "."))
            continue
        if tp is typing.Any:
            continue  # a config group of its own, documented below
        rows.append(f"| `{key}` | {_type_name(tp)} | {_default(field)} |")
    return rows


def _section(title: str, schema, prefix: str) -> list[str]:
    doc = plain(schema.__doc__ or "")
    if doc.startswith(schema.__name__ + "("):  # the signature dataclasses write for an undocumented class
        doc = ""
    return [f"### {title}", "", *([doc, ""] if doc else []), "| key | type | default |", "|---|---|---|",
            *schema_rows(schema, prefix), ""]


def configuration_reference() -> str:
    """Every config group option's keys, types and defaults, from the schemas
    (the top-level keys, then each plant, controller, scenario and cart)."""
    from cpsmc.config import compose

    lines = ["## Every key, from the schemas", "",
             "Generated from the structured configs when the site is built; `conf/` files set the values "
             "an option starts from (`conf/<group>/<option>.yaml`).", ""]
    lines += _section("Top level", compose.Config, "")
    for name, schema in compose.plant_schemas().items():
        lines += _section(f"`plant={name}`", schema, "plant.")
    from cpsmc.controllers import CONTROLLERS

    for name in CONTROLLERS.names():
        lines += _section(f"`controller={name}`", compose.controller_schema(name), "controller.")
    for name, schema in compose.SCENARIO_SCHEMAS.items():
        lines += _section(f"`scenario={name}`", schema, "scenario.")
    for name, schema in compose.cart_schemas().items():
        lines += _section(f"`hal={name}`", schema, "hal.")
    return "\n".join(lines)


def layers_reference() -> str:
    """One paragraph per layer, bottom first: its folder and its docstring."""
    out = []
    for folder in LAYER_ORDER:
        init = PACKAGE / folder / "__init__.py"
        doc = ast.get_docstring(ast.parse(init.read_text()))
        if not doc:
            raise ValueError(f"cpsmc/{folder}/__init__.py has no docstring")
        out += [f"### `cpsmc/{folder}/`", "", plain(doc), ""]
    return "\n".join(out)


def on_page_markdown(markdown: str, page, config, files) -> str:
    """MkDocs' hook: fill the markers of a page."""
    if CONFIGURATION in markdown:
        markdown = markdown.replace(CONFIGURATION, configuration_reference())
    if LAYERS in markdown:
        markdown = markdown.replace(LAYERS, layers_reference())
    return markdown
