"""The code a class or function depends on, as bytes hashed: the files of the
distribution that provides it, or its package directory, or its module file
(:func:`class_code`). The results store keys a job by it
(:mod:`cpsmc.io.store`), and a controller's compiled kernels are cached under
it (:mod:`cpsmc.numerics.lawkernels`), so that an edit anywhere in a plug-in
is seen by both."""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

from cpsmc.common.importlib_private import distributions_of
from cpsmc.common.resources import PACKAGE


class Unfileable(Exception):
    """The code cannot be read (no source file), so no identity says what computed it."""


#: Folders under a package that hold what runs write, not code: a run started in the
#: package's directory must not change the package's hash.
NOT_CODE = ("__pycache__", "outputs", "multirun")

#: The files an installer writes into a distribution's ``.dist-info`` about the
#: install itself, not the code: where it came from (PEP 610 ``direct_url.json``,
#: a path that differs between two installs of the same code), which tool
#: (``INSTALLER``), whether it was asked for (``REQUESTED``), uv's notes of its
#: build and cache (``uv_build.json``, ``uv_cache.json``, with a timestamp) and the
#: list of files with their hashes (``RECORD``, which lists those too). The same
#: code installed twice, from two folders or by pip and by uv, is the same code.
INSTALL_RECORDS = ("RECORD", "direct_url.json", "INSTALLER", "REQUESTED", "uv_build.json", "uv_cache.json")


def hash_tree(digest, root: Path, suffixes=(".py", ".yaml", ".dbc", ".json")) -> None:
    """Feed ``digest`` the relative path and bytes of every source and data
    file under ``root`` (``suffixes`` None: every file), in order; hidden
    folders (``.cpsmc/``, ``.git/``), :data:`NOT_CODE` and a build's
    metadata (``*.egg-info``) are not code."""
    for path in sorted(root.rglob("*")):
        parts = path.relative_to(root).parts[:-1]
        if any(part.startswith(".") or part in NOT_CODE or part.endswith(".egg-info") for part in parts):
            continue
        if (suffixes is None or path.suffix in suffixes) and path.suffix != ".pyc" and path.is_file():
            digest.update(str(path.relative_to(root)).encode())
            digest.update(path.read_bytes())


def is_cpsmc_code(cls) -> bool:
    """A class (or function) of cpsmc itself, whose sources cpsmc hashes as a whole."""
    module = sys.modules.get(cls.__module__)
    where = getattr(module, "__file__", None)
    return bool(where) and Path(where).resolve().is_relative_to(PACKAGE)


def _editable_root(dist) -> Path | None:
    """The project folder of an editable install (PEP 610 ``direct_url.json``), or None."""
    import json
    from urllib.parse import unquote, urlparse

    try:
        url = json.loads(dist.read_text("direct_url.json") or "{}")
    except (OSError, ValueError):
        return None
    if not (url.get("dir_info") or {}).get("editable") or not str(url.get("url", "")).startswith("file:"):
        return None
    return Path(unquote(urlparse(url["url"]).path)).resolve()


def class_code(cls) -> dict:
    """The code of a plug-in class and the SHA-256 of every file it may read:
    an installed distribution's files (its name and version too; not the
    installer's :data:`INSTALL_RECORDS`); for an
    editable install, every file of its project folder; for a package on the
    path, every file of its top package's folder (data files included); for a
    top-level module, its file and the other modules of its folder that are
    imported (a data file beside a single module is not seen: put such a
    plug-in in a package). Raises :class:`Unfileable` for a class with no
    source file. Hashed afresh at every call, never remembered: a data file a
    plug-in reads at each run may change while a process runs."""
    from importlib.metadata import distribution

    module = sys.modules.get(cls.__module__)
    where = getattr(module, "__file__", None)
    if cls.__module__ == "__main__" or not where or not Path(where).is_file():
        raise Unfileable(f"{cls.__module__}.{cls.__qualname__} has no source file to hash "
                         f"(defined in __main__ or a notebook)")
    where = Path(where).resolve()
    top = cls.__module__.split(".")[0]
    digest = hashlib.sha256()
    record = {"class": f"{cls.__module__}.{cls.__qualname__}"}
    for dist_name in distributions_of(top):
        dist = distribution(dist_name)
        files = {Path(dist.locate_file(f)).resolve(): f for f in (dist.files or [])}  # path -> as RECORD names it
        if where in files:  # an installed distribution: every file it installed, by where it installed it
            for path in sorted(p for p in files if p.is_file() and p.suffix != ".pyc"
                               and not (p.parent.name.endswith(".dist-info") and p.name in INSTALL_RECORDS)):
                digest.update(files[path].as_posix().encode())
                digest.update(path.read_bytes())
            record.update(distribution=dist.metadata["Name"], version=dist.version, sha256=digest.hexdigest())
            return record
        root = _editable_root(dist)
        if root is not None and where.is_relative_to(root):  # an editable install: its whole project
            hash_tree(digest, root, suffixes=None)
            record.update(distribution=dist.metadata["Name"], version=dist.version, sha256=digest.hexdigest())
            return record
    package = where.parent if where.name == "__init__.py" or "." in cls.__module__ else None
    if package is not None:
        while (package.parent / "__init__.py").is_file():
            package = package.parent
        hash_tree(digest, package, suffixes=None)
    else:  # a module on its own: it and the modules of its folder it brought in
        folder = where.parent
        beside = {Path(m.__file__).resolve() for m in list(sys.modules.values())
                  if getattr(m, "__file__", None) and "." not in m.__name__}
        for path in sorted(p for p in beside if p.parent == folder and p.suffix == ".py" and p.is_file()):
            digest.update(path.name.encode())
            digest.update(path.read_bytes())
    record["sha256"] = digest.hexdigest()
    return record
