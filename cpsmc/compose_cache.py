"""Hydra compositions kept across commands, like numba's compiled kernels.

Composing one job costs Hydra about 0.1 s (defaults tree, YAML, schema
merges): a third of ``-m experiment=table1``'s start-up. A composition is a
pure function of what it reads, so it is filed once and handed out again
when nothing it read has changed:

==================  ===========================================================
part of the key     what it covers
==================  ===========================================================
the call            config name, overrides, run mode, Hydra's validation flags
the process         working directory (``hydra.runtime.cwd``), job name,
                    Hydra / OmegaConf / Python versions, the loader's search path
the sources read    checked on every hit: each config source the composition
                    recorded (``hydra.runtime.config_sources``): every
                    ``*.yaml`` of a file or package directory (path, size,
                    mtime), and every ConfigStore entry (its pickled node: the
                    schemas' fields, types and defaults)
the environment     checked on every hit: the values of ``hydra.job.env_copy``
==================  ===========================================================

An entry is the composed config pickled the moment Hydra returns it, without
its resolver cache (``${now:}`` resolves afresh: each command its own output
directory). A config that cannot be
pickled (a schema class defined in ``__main__``), a source that is not a
directory (a zipped package) or any error in the cache itself means: compose
as usual. ``CPSMC_COMPOSE_CACHE=0`` turns it off, ``CPSMC_COMPOSE_CACHE=DIR``
keeps the entries in DIR; by default they live in ``<cache dir>/compose``
(``CPSMC_CACHE_DIR``, else ``$XDG_CACHE_HOME/cpsmc`` or ``~/.cache/cpsmc``),
at most ``MAX_ENTRIES`` of them (least recently used go first). Tested: a sweep from the cache writes every ``.hydra`` file and
table exactly as one composed by Hydra; an edited YAML, a changed schema and
a changed ``env_copy`` variable each compose afresh.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import sys
from pathlib import Path
from typing import Optional

FORMAT = 1  # of an entry; a change makes every older entry a miss
MAX_ENTRIES = 2000  # about 20-100 kB each
ENV = "CPSMC_COMPOSE_CACHE"

#: Directory fingerprints within one command (:func:`session`); None outside
#: one (a notebook composes again after editing a file): walked each time.
_file_fingerprints: Optional[dict[str, Optional[str]]] = None


@contextlib.contextmanager
def session():
    """One command: each config directory is walked once (about 10 ms)."""
    global _file_fingerprints
    outer, _file_fingerprints = _file_fingerprints, {}
    try:
        yield
    finally:
        _file_fingerprints = outer


def enabled() -> bool:
    return os.environ.get(ENV, "1") != "0"


def cache_root() -> Path:
    """``CPSMC_COMPOSE_CACHE`` if it names a directory, else ``<cache dir>/compose``."""
    from cpsmc.lawkernels import cache_dir

    setting = os.environ.get(ENV, "1")
    return Path(setting) if setting not in ("", "1") else cache_dir() / "compose"


def _directory_fingerprint(root: Path) -> Optional[str]:
    """Every YAML file under ``root`` by relative path, size and mtime (ns)."""
    if not root.is_dir():
        return None
    digest = hashlib.sha256()
    for directory, subdirs, files in os.walk(root):
        subdirs.sort()
        for name in sorted(files):
            if name.endswith((".yaml", ".yml")):
                path = os.path.join(directory, name)
                st = os.stat(path)
                digest.update(f"{os.path.relpath(path, root)}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return digest.hexdigest()


def _package_dir(module: str) -> Optional[Path]:
    import importlib.util

    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        return None
    locations = list(spec.submodule_search_locations or []) if spec is not None else []
    return Path(locations[0]) if len(locations) == 1 else None


def _config_store_fingerprint() -> Optional[str]:
    """Every ConfigStore entry, pickled (recomputed each time: a plug-in may
    store a schema between two compositions)."""
    from hydra.core.config_store import ConfigStore

    digest = hashlib.sha256()

    def walk(tree: dict, prefix: str) -> None:
        for name in sorted(tree):
            item = tree[name]
            if isinstance(item, dict):
                walk(item, f"{prefix}{name}/")
            else:
                digest.update(f"{prefix}{name}\0{item.group}\0{item.package}\0{item.provider}\0".encode())
                digest.update(pickle.dumps(item.node, protocol=pickle.HIGHEST_PROTOCOL))

    try:
        walk(ConfigStore.instance().repo, "")
    except Exception:  # a schema that does not pickle: nothing here can be trusted to be the same
        return None
    return digest.hexdigest()


def source_fingerprint(scheme: str, path: str) -> Optional[str]:
    """What a composition read from one config source; None: cannot tell."""
    if scheme == "structured":
        return _config_store_fingerprint()
    key = f"{scheme}://{path}"
    if _file_fingerprints is not None and key in _file_fingerprints:
        return _file_fingerprints[key]
    if scheme == "file":
        found = _directory_fingerprint(Path(path))
    elif scheme == "pkg":
        root = _package_dir(path.replace("/", "."))
        found = None if root is None else _directory_fingerprint(root)
    else:
        found = None
    if _file_fingerprints is not None:
        _file_fingerprints[key] = found
    return found


def _key(loader, config_name, overrides, run_mode, from_shell, validate_sweep_overrides) -> str:
    import hydra
    import omegaconf
    from hydra.core.utils import JobRuntime

    sources = [(s.provider, s.full_path()) for s in loader.repository.get_sources()]
    parts = (FORMAT, sys.version, hydra.__version__, omegaconf.__version__, os.getcwd(),
             JobRuntime.instance().conf.get("name"),
             sources, config_name, list(overrides), str(run_mode), bool(from_shell), bool(validate_sweep_overrides))
    return hashlib.sha256(repr(parts).encode()).hexdigest()


def _facts(cfg) -> Optional[dict]:
    """What a hit is checked against: each source's fingerprint, the env_copy values."""
    sources = [(str(s.schema), str(s.path)) for s in cfg.hydra.runtime.config_sources]
    fingerprints = [source_fingerprint(scheme, path) for scheme, path in sources]
    if any(f is None for f in fingerprints):
        return None
    return {"sources": list(zip(sources, fingerprints)),
            "env": {k: os.environ.get(k) for k in cfg.hydra.job.env_copy}}


def _still_true(facts: dict) -> bool:
    return all(source_fingerprint(scheme, path) == f for (scheme, path), f in facts["sources"]) and \
        all(os.environ.get(k) == v for k, v in facts["env"].items())


def lookup(key: str):
    """The cached composition of ``key``, or None."""
    path = cache_root() / f"{key}.pkl"
    try:
        with open(path, "rb") as f:
            facts = pickle.load(f)
            if not _still_true(facts):
                return None
            cfg = pickle.load(f)
        os.utime(path)  # recently used
        return cfg
    except Exception:  # no entry, an unreadable one, a class gone since: compose
        return None


def file(key: str, cfg) -> None:
    """File the composition ``cfg`` (as just returned by Hydra) under ``key``."""
    try:
        facts = _facts(cfg)
        if facts is None:
            return
        blob = pickle.dumps(facts, protocol=pickle.HIGHEST_PROTOCOL) + _without_resolved(cfg)
        root = cache_root()
        root.mkdir(parents=True, exist_ok=True)
        tmp = root / f".{key}.{os.getpid()}.tmp"
        tmp.write_bytes(blob)
        os.replace(tmp, root / f"{key}.pkl")
        _prune(root)
    except Exception:  # a config that does not pickle, a cache that cannot be written: nothing lost
        pass


_pruned = False  # once per process: a sweep files hundreds of entries


def _without_resolved(cfg) -> bytes:
    """``cfg`` pickled without its resolver cache: Hydra's composition has
    resolved ``${now:}`` already (the default output directories), and a kept
    timestamp would send the next command into the last one's directory."""
    from omegaconf import OmegaConf

    resolved = OmegaConf.get_cache(cfg)
    OmegaConf.clear_cache(cfg)
    try:
        return pickle.dumps(cfg, protocol=pickle.HIGHEST_PROTOCOL)
    finally:
        OmegaConf.set_cache(cfg, resolved)


def _prune(root: Path) -> None:
    """Keep the ``MAX_ENTRIES`` most recently used entries."""
    global _pruned
    if _pruned:
        return
    _pruned = True
    entries = list(root.glob("*.pkl"))
    if len(entries) <= MAX_ENTRIES:
        return
    entries.sort(key=lambda p: p.stat().st_mtime)
    for old in entries[:len(entries) - MAX_ENTRIES]:
        old.unlink(missing_ok=True)


#: Output directories differ on every command (a timestamp, a benchmark's
#: scratch dir) and change nothing else of a composition: a plain string
#: override of one of these keys is composed as a placeholder and put back
#: in (its value and its text in ``hydra.overrides.hydra``), so one entry
#: serves every directory.
DIR_KEYS = ("hydra.run.dir", "hydra.sweep.dir")
PLACEHOLDER = "cpsmc-compose-cache-dir-"


def _with_placeholders(overrides: list[str]) -> tuple[list[str], list[tuple[str, str, object]]]:
    """(overrides with each plain directory value a placeholder, the replaced
    (placeholder override, original override, value))."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    out, replaced = [], []
    for text in overrides:
        key = text.partition("=")[0]
        if key in DIR_KEYS:
            parsed = OverridesParser.create().parse_overrides([text])[0]
            value = parsed.value()
            if parsed.is_sweep_override() or parsed.is_add() or parsed.is_delete() or not isinstance(value, str):
                out.append(text)
                continue
            stand_in = f"{key}={PLACEHOLDER}{len(replaced)}"
            out.append(stand_in)
            replaced.append((stand_in, text, value))
        else:
            out.append(text)
    return out, replaced


def _put_back(cfg, replaced) -> None:
    """The real directories into a composition of placeholders."""
    from omegaconf import OmegaConf

    texts = {stand_in: text for stand_in, text, _ in replaced}
    hydra_overrides = cfg.hydra.overrides.hydra
    for i, text in enumerate(list(hydra_overrides)):
        if text in texts:
            hydra_overrides[i] = texts[text]
    for stand_in, _, value in replaced:
        OmegaConf.update(cfg, stand_in.partition("=")[0], value, merge=True)


def _placeholders_only_where_expected(cfg, replaced) -> bool:
    """Each placeholder is its override's text and, the last of its key, the
    key's value: nowhere else."""
    from omegaconf import OmegaConf

    blob = _without_resolved(cfg)  # what is filed
    last = {stand_in.partition("=")[0]: stand_in for stand_in, _, _ in replaced}
    for stand_in, _, _ in replaced:
        key, _, token = stand_in.partition("=")
        is_value = last[key] == stand_in
        if is_value and OmegaConf.select(cfg, key) != token:
            return False
        if list(cfg.hydra.overrides.hydra).count(stand_in) != 1 or blob.count(token.encode()) != 1 + is_value:
            return False
    return True


def install() -> None:
    """Route ``ConfigLoaderImpl.load_configuration`` in this process through the cache."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl

    original = ConfigLoaderImpl.load_configuration
    if getattr(original, "compose_cache", False):
        return

    def load_configuration(self, config_name, overrides, run_mode, from_shell=True, validate_sweep_overrides=True):
        def compose(given):
            return original(self, config_name, given, run_mode, from_shell, validate_sweep_overrides)

        if not enabled():
            return compose(overrides)
        try:
            stand_ins, replaced = _with_placeholders(list(overrides))
            key = _key(self, config_name, stand_ins, run_mode, from_shell, validate_sweep_overrides)
        except Exception:  # an override Hydra's parser refuses: it says why
            return compose(overrides)
        cfg = lookup(key)
        if cfg is None:
            try:
                cfg = compose(stand_ins)
            except Exception as exc:  # said in the user's own words, with the real overrides
                if os.environ.get("CPSMC_DEBUG"):
                    print(f"compose cache: {exc!r}", file=sys.stderr)
                return compose(overrides)
            if replaced and not _placeholders_only_where_expected(cfg, replaced):
                return compose(overrides)
            file(key, cfg)
        _put_back(cfg, replaced)
        return cfg

    load_configuration.compose_cache = True
    load_configuration.wrapped = original
    ConfigLoaderImpl.load_configuration = load_configuration
