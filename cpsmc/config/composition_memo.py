"""Compositions remembered within one process, keyed by everything they read.

A Hydra composition is slow (YAML parsing, OmegaConf merges over the
schemas), and the Python API, the Gymnasium environments and the studies
compose the same few configs again and again: every
``gymnasium.make("cpsmc/CartPole-v0")`` composes its environment's config.
:class:`CompositionMemo` remembers a composition under a key made of all
that Hydra reads to compose it:

- the config name, the overrides and Hydra's version base;
- for every source on Hydra's search path (``ConfigLoader.get_search_path``,
  search-path plug-ins included): a ``file://`` directory's files and a
  ``pkg://`` package's resources, by relative name and SHA-256 of their
  bytes (absent ones too), and for ``structured://`` every node of Hydra's
  ConfigStore (cpsmc's schemas, plug-ins' and Hydra's own), by its name,
  group, package and a digest of its content, with each class it names
  counted by identity (a class defined again is another class) and, for a
  dataclass, by its fields and their defaults (a default changed in place
  is another input).

The key is computed again at every call, so an edited, added or removed
config file (whatever its size and modification time), or a node stored
anew, makes another key: a remembered composition is returned only when it
is what composing again would give. The memo lives in memory only: nothing
is written, nothing is read back from disk. Each call returns a copy, so a
caller that changes its config changes nothing else.

Not remembered (composed every time): overrides that call a function of
Hydra's override grammar (``shuffle`` draws at random) or hold an
interpolation (a resolver in an override is called while composing); a
config file or ConfigStore node whose defaults list calls a resolver
(``${oc.env:X}``: Hydra resolves the defaults list while it composes, on
what no key covers); a composition that read other sources than the key
(``hydra.searchpath``, in an override or a config, however set); a search
path with a source of another scheme; and a source that cannot be read or a
node that cannot be digested (a key that cannot be made is never an error).
``benchmarks/bench_compose.py`` measures what a remembered composition saves.
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import hashlib
import io
import pickle
import re
import typing
from importlib import resources
from pathlib import Path
from typing import Callable, Optional

#: How many compositions one process remembers (the least recently used goes first).
SIZE = 64


def _class_description(cls: type) -> tuple[str, list]:
    """A class by name and identity (two classes of one name, a notebook cell
    run twice, are two inputs) and, for a dataclass, by its fields: their
    names, types and defaults, as OmegaConf reads them when it merges a node
    of that class; with the classes those types name (to be described too)."""
    text = f"{cls.__module__}.{cls.__qualname__}@{id(cls)}"
    if not dataclasses.is_dataclass(cls):
        return text, []
    parts, named = [text], []
    try:  # the annotations as types (a module with ``from __future__ import annotations`` has strings)
        hints = typing.get_type_hints(cls)
    except Exception:  # a name it cannot resolve: the annotation's text, and no class behind it
        hints = {}
    for field in dataclasses.fields(cls):
        if field.default is not dataclasses.MISSING:
            default = repr(field.default)
        elif field.default_factory is not dataclasses.MISSING:
            default = repr(field.default_factory())
        else:
            default = "-"
        parts.append(f"{field.name}:{field.type!r}={default}")
        named.extend(_types_in(hints.get(field.name, field.type)))
    return "|".join(parts), named


def _types_in(annotation) -> list:
    """The classes an annotation names (``Optional[list[X]]`` → X and list)."""
    out, stack = [], [annotation]
    while stack:
        a = stack.pop()
        if isinstance(a, type):
            out.append(a)
        stack.extend(typing.get_args(a))
    return out


class _Digest(pickle.Pickler):
    """A pickle of a ConfigStore node in which each class it refers to is
    named by identity, and described (:func:`_class_description`, with the
    classes its fields name) into ``described``, once per key: a class
    defined again, or a dataclass whose defaults were changed in place, is
    another input."""

    def __init__(self, out, described: dict):
        super().__init__(out, protocol=pickle.HIGHEST_PROTOCOL)
        self.described = described  # id(class) -> its description, in the order first met

    def reducer_override(self, obj):
        if isinstance(obj, type):  # (the pickle is only hashed, never loaded)
            stack = [obj]
            while stack:
                cls = stack.pop()
                if id(cls) not in self.described:
                    self.described[id(cls)], named = _class_description(cls)
                    stack.extend(named)
            return format, (f"{obj.__module__}.{obj.__qualname__}@{id(obj)}",)
        return NotImplemented


def _node_digest(node, described: dict) -> bytes:
    """SHA-256 of ``node``'s :class:`_Digest`; ``described``: the class
    descriptions made so far for the same key (each made once per key)."""
    out = io.BytesIO()
    _Digest(out, described).dump(node)
    return hashlib.sha256(out.getvalue()).digest()


class _NotRemembered(Exception):
    """A composition whose inputs the key cannot cover."""


#: A resolver call (``${oc.env:X}``, ``${now:...}``) rather than a group's choice (``${controller}``).
_RESOLVER = re.compile(rb"\$\{\s*[\w.]+\s*:")


def _resolved_in_defaults(text: bytes) -> bool:
    """Whether a config file's defaults list calls a resolver: Hydra resolves
    it while it composes, on whatever the resolver reads (the environment,
    the clock), which no key covers. (The file's values stay interpolations
    in the composed config, resolved when read.)"""
    if not _RESOLVER.search(text):
        return False
    inside = False
    for line in text.splitlines():
        if line.startswith(b"defaults:"):
            inside = True
            if _RESOLVER.search(line):
                return True
            continue
        if inside and line[:1] not in (b" ", b"-", b"#", b"\t", b""):
            inside = False
        if inside and _RESOLVER.search(line):
            return True
    return False


def _tree_digest(root) -> bytes:
    """SHA-256 over the relative names and bytes of every file below
    ``root`` (a :class:`pathlib.Path` or an importlib resource), in name order."""
    h = hashlib.sha256()

    def walk(node, name: str) -> None:
        for child in sorted(node.iterdir(), key=lambda c: c.name):
            rel = f"{name}/{child.name}"
            if child.is_dir():
                if child.name != "__pycache__":
                    walk(child, rel)
            elif child.is_file():
                data = child.read_bytes()
                if child.name.endswith(".yaml") and _resolved_in_defaults(data):
                    raise _NotRemembered(f"{rel}: a resolver in its defaults list")
                # (a name as the file system holds it: one that is no UTF-8 is a name all the same)
                h.update(rel.encode("utf-8", "surrogateescape") + f"\0{len(data)}\0".encode())
                h.update(data)

    walk(root, "")
    return h.digest()


def _store_digest() -> bytes:
    from hydra.core.config_store import ConfigStore

    h = hashlib.sha256()
    described: dict = {}

    def walk(tree: dict, group: str) -> None:
        for name in sorted(tree):
            entry = tree[name]
            if isinstance(entry, dict):
                walk(entry, f"{group}/{name}")
            else:
                h.update(repr((group, entry.name, entry.group, entry.package, entry.provider)).encode())
                defaults = entry.node.get("defaults") if hasattr(entry.node, "get") else None
                if defaults is not None and _RESOLVER.search(repr(defaults).encode()):
                    raise _NotRemembered(f"{group}/{name}: a resolver in its defaults list")
                h.update(_node_digest(entry.node, described))

    walk(ConfigStore.instance().repo, "")
    for text in described.values():  # every class the nodes name, and those their fields name
        h.update(text.encode())
    return h.digest()


def _source(path: str) -> tuple[str, str]:
    """A search-path element's (scheme, where), ``where`` as Hydra's
    ``hydra.runtime.config_sources`` names it (a package dotted)."""
    scheme, sep, where = path.partition("://")
    if not sep:  # Hydra's search path names a directory without its file:// scheme
        return "file", path
    return scheme, where.replace("/", ".").strip(".") if scheme == "pkg" else where


def _source_digest(path: str) -> Optional[bytes]:
    """What one search-path source holds; None for a scheme not read here."""
    scheme, where = _source(path)
    if scheme == "structured":
        return _store_digest()
    if scheme == "file":
        directory = Path(where)
        return _tree_digest(directory) if directory.is_dir() else b"absent"
    if scheme == "pkg":
        try:
            return _tree_digest(resources.files(where))
        except (ModuleNotFoundError, TypeError, FileNotFoundError, NotADirectoryError):
            return b"absent"
    return None


class CompositionMemo:
    """Compositions of this process under a key of everything they read
    (see the module's docstring). Call :meth:`compose` inside an
    initialized Hydra (``hydra.initialize_config_dir``)."""

    def __init__(self, size: int = SIZE):
        self.size = size
        self._entries: collections.OrderedDict = collections.OrderedDict()
        self.hits = 0  # compositions answered from memory, this process

    def clear(self) -> None:
        """Forget every composition (the next of each is composed by Hydra)."""
        self._entries.clear()

    def key(self, config_name: str, overrides: list[str]) -> Optional[bytes]:
        """The key of composing ``config_name`` with ``overrides`` on the
        initialized Hydra's search path now; None when it is not remembered."""
        return self._key_and_sources(config_name, overrides)[0]

    def _key_and_sources(self, config_name: str, overrides: list[str]) -> tuple[Optional[bytes], list]:
        """(the key, the (provider, path) of each search-path source it read,
        as Hydra names them in ``hydra.runtime.config_sources``)."""
        from hydra import version
        from hydra.core.global_hydra import GlobalHydra

        if any("(" in o or "${" in o for o in overrides):  # a grammar function, an interpolation
            return None, []
        h = hashlib.sha256(repr((config_name, list(overrides), str(version.getbase()))).encode())
        sources = []
        try:
            for element in GlobalHydra.instance().config_loader().get_search_path().get_path():
                sources.append((element.provider, _source(element.path)[1]))
                digest = _source_digest(element.path)
                if digest is None:
                    return None, []
                h.update(f"{element.provider}\0{element.path}\0".encode("utf-8", "surrogateescape"))
                h.update(digest)
        except Exception:  # unreadable, resolved while composing, not digestible: composed every time
            return None, []  # (a key that cannot be made is never an error: Hydra composes as without a memo)
        return h.digest(), sources

    def compose(self, config_name: str, overrides: list[str], compose_with_hydra_node: Callable):
        """The composition of ``config_name`` with ``overrides``, without its
        ``hydra`` node: a copy of the remembered one if the key matches, else
        ``compose_with_hydra_node()`` (Hydra's ``compose`` with
        ``return_hydra_config=True``), which is remembered only if it read
        exactly the sources the key read (its ``hydra.runtime.config_sources``:
        ``hydra.searchpath``, however set, adds others) and the key is the
        same after composing (nothing it read changed meanwhile)."""
        from omegaconf import open_dict

        key, sources = self._key_and_sources(config_name, overrides)
        if key is not None and key in self._entries:
            self._entries.move_to_end(key)
            self.hits += 1
            return copy.deepcopy(self._entries[key])
        cfg = compose_with_hydra_node()
        read = [(source.provider, source.path) for source in cfg.hydra.runtime.config_sources] \
            if "hydra" in cfg else None
        if "hydra" in cfg:  # as Hydra's compose(return_hydra_config=False) removes it
            with open_dict(cfg):
                del cfg["hydra"]
        # Remembered only if it read exactly the sources the key read (hydra.searchpath adds
        # others) and they did not change while Hydra composed (the key, computed again, is the same).
        if key is not None and read == sources and self.key(config_name, overrides) == key:
            self._entries[key] = copy.deepcopy(cfg)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)
        return cfg
