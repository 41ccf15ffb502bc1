"""Registries of extensions: one per kind, filled by cpsmc and by entry points.

A third-party package extends cpsmc without editing it, as python-can's
interfaces do: it names its classes in its own ``pyproject.toml``::

    [project.entry-points."cpsmc.controllers"]
    mylaw = "mypkg.laws:MyLaw"

=====================  ========================================  ===================================
entry-point group      registry                                  what an entry provides
=====================  ========================================  ===================================
``cpsmc.controllers``  :data:`cpsmc.controllers.CONTROLLERS`     a control law (docs/controllers.md)
``cpsmc.plants``       :data:`cpsmc.plants.PLANTS`               a plant backend
``cpsmc.events``       :data:`cpsmc.core.scenarios.EVENTS`       a scenario's plant event
``cpsmc.carts``        :data:`cpsmc.hal.CARTS`                   a cart backend (docs/backend.md)
``cpsmc.studies``      :data:`cpsmc.analysis.report.STUDIES`     a study's sweep writer
``can.interface``      python-can's own                          a CAN interface
=====================  ========================================  ===================================

Entry points are loaded on first look-up; a broken one is skipped with a
warning that names it, so one bad plug-in never takes cpsmc down, and a
config that asks for it is told why it is missing (:func:`why_missing`). An
entry point that takes a name cpsmc already has is skipped with a warning
naming both.
"""

from __future__ import annotations

import warnings
from importlib.metadata import entry_points
from typing import Callable, Iterator, Optional

from cpsmc.common.errors import first_line


#: config group → the registry whose names are its options (``controller``, ``plant``, ``hal``).
BY_CONFIG_GROUP: dict[str, "Registry"] = {}


class Registry:
    """name → class, for one kind of extension.

    what: the kind, for messages ("controller"); group: the entry-point group;
    key: how a class names itself when registered without a name;
    config_group: the config group whose options these names are, if any.
    """

    def __init__(self, what: str, group: str, key: Callable[[type], str],
                 validate: Optional[Callable[[type], None]] = None, config_group: Optional[str] = None,
                 lazy: bool = False):
        self.what, self.group, self._key = what, group, key
        self.lazy = lazy  # entry points imported on first get(), not when the names are listed
        self.validate = validate  # raises for a class that breaks the kind's contract
        self._items: dict[str, type] = {}
        self._builtin: list[str] = []
        self._loaded = False
        self.broken: dict[str, str] = {}  # entry-point name → why it was not loaded
        self._own: set[str] = set()  # names of the entry points of cpsmc's own distribution
        if config_group:
            BY_CONFIG_GROUP[config_group] = self

    def register(self, cls: type, name: Optional[str] = None, builtin: bool = False) -> type:
        """Add ``cls`` under ``name`` (default: its own name); returns ``cls``.
        Registering a second, different class under a taken name is refused."""
        name = name or self._key(cls)
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"{self.what}: name must be an identifier, got {name!r}")
        if self.validate is not None:
            self.validate(cls)
        if hasattr(cls, "name") and not getattr(cls, "name"):
            cls.name = name  # a class registered by entry point is known by that name
        old = self._items.get(name)
        if isinstance(old, str):
            old = None  # a lazy entry is replaced by the class itself
        if old is not None and old is not cls and _qualname(old) != _qualname(cls):
            raise ValueError(f"{self.what} {name!r} is already registered ({_qualname(old)})")
        self._items[name] = cls
        if builtin and name not in self._builtin:
            self._builtin.append(name)
        return cls

    def register_lazy(self, name: str, target: str, builtin: bool = False) -> None:
        """Register ``"module:attr"`` under ``name``, imported on first :meth:`get`
        (a plant whose module pulls in a heavy library, say)."""
        self._items.setdefault(name, target)
        if builtin and name not in self._builtin:
            self._builtin.append(name)

    def _resolve(self, name: str) -> type:
        item = self._items[name]
        if isinstance(item, str):
            import importlib

            module, attr = item.split(":")
            item = getattr(importlib.import_module(module), attr)
            self._items[name] = item
            if self.validate is not None:
                self.validate(item)
        return item

    def _load_entry_points(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        found = list(entry_points(group=self.group))
        dists: dict[int, bool] = {}  # one read of a distribution's metadata, whatever its entry points
        for ep in found:
            if id(ep.dist) not in dists:
                dists[id(ep.dist)] = _is_own(ep)
        own = {id(ep): dists[id(ep.dist)] for ep in found}
        # cpsmc's own first: a plug-in that takes one of their names is the one refused.
        found.sort(key=lambda ep: not own[id(ep)])
        self._own.update(ep.name for ep in found if own[id(ep)])
        for ep in found:
            if ep.name in self._items:
                taken = self._items[ep.name]
                where = taken.replace(":", ".") if isinstance(taken, str) else _qualname(taken)
                if where != ep.value.replace(":", "."):  # another class under that name
                    owner = ("cpsmc's own" if ep.name in self._builtin or ep.name in self._own
                             else "already registered as a")
                    warnings.warn(f"{self.group}: entry point {ep.name!r} ({ep.value}) not loaded: "
                                  f"{ep.name!r} is {owner} {self.what} ({where}); give the plug-in's "
                                  "another name", stacklevel=2)
                continue
            if self.lazy:
                self.register_lazy(ep.name, ep.value)
                continue
            try:
                cls = ep.load()
                self.register(cls, ep.name)
            except Exception as exc:  # one broken plug-in must not break the rest
                reason = first_line(exc)
                self.broken[ep.name] = f"entry point {ep.value} failed to load: {reason}"
                warnings.warn(f"{self.group}: entry point {ep.name!r} ({ep.value}) not loaded: {reason}",
                              stacklevel=2)

    def get(self, name) -> type:
        """The class registered as ``name``; a ValueError naming the options if none."""
        self._load_entry_points()
        try:
            return self._resolve(name)
        except (KeyError, TypeError):
            hint = ""
            if self.lazy and not self._own:  # cpsmc's own entry points are not there at all
                hint = ("; cpsmc's own come from its entry points: install this checkout again "
                        "(pip install -e .)")
            raise ValueError(f"name: no {self.what} {name!r} (registered: {', '.join(self.names()) or 'none'})"
                             f"{hint}") from None
        except Exception as exc:  # a lazy entry whose module does not import
            self.broken[name] = f"{self._items[name]} failed to load: {first_line(exc)}"
            raise ValueError(f"name: {self.what} {name!r}: {self.broken[name]}") from exc

    def names(self) -> list[str]:
        """Every registered name: cpsmc's own first, in their order, then the rest sorted."""
        self._load_entry_points()
        rest = sorted(n for n in self._items if n not in self._builtin)
        return [*self._builtin, *rest]

    def __contains__(self, name) -> bool:
        self._load_entry_points()
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def items(self):
        return [(n, self._resolve(n)) for n in self.names()]


def why_missing(config_group: str, name: str) -> Optional[str]:
    """Why option ``name`` of ``config_group`` is not there, when a plug-in
    meant to provide it failed to load; else None."""
    registry = BY_CONFIG_GROUP.get(config_group)
    if registry is None:
        return None
    registry._load_entry_points()
    return registry.broken.get(name)


def _is_own(ep) -> bool:
    """An entry point of cpsmc's own distribution (its built-in carts and studies)."""
    dist = getattr(ep, "dist", None)
    return dist is not None and (dist.metadata["Name"] or "").lower() == "cpsmc"


def _qualname(cls) -> str:
    return f"{getattr(cls, '__module__', '?')}.{getattr(cls, '__qualname__', cls)}"
