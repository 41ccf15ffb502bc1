"""The run's output directory, decided and claimed before Hydra writes anything.

Hydra creates its run (or sweep) directory and writes ``.hydra/`` into it
before our job starts, so the checks live in the command line's preflight:

* the name fits the file system: a component longer than ``NAME_MAX`` bytes
  (eight long overrides in the default ``TIME_OVERRIDES`` name) is cut and
  given a hash of the whole, so two different runs never share a name; the
  full overrides stay in ``.hydra/overrides.yaml``;
* the directory can be created and written (not under ``/proc``, not a file);
* it is *claimed*: an exclusive lock (``fcntl.flock``) on ``.cpsmc.lock`` in
  it, held by this process until it exits, so a second run into the same
  directory at the same time is refused instead of interleaving its files;
* a directory that already holds a finished run (``metrics.json``) is not
  overwritten silently: the run is refused.

Hydra is then told the very directory (``hydra.run.dir=...``), so the name
checked is the name used.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import os
from pathlib import Path

from cpsmc.common.errors import ConfigError

NAME_MAX = 255  # bytes in one path component (Linux, macOS)
LOCK_FILE = ".cpsmc.lock"
_held: list = []  # lock files held for the life of the process


def fit_name(path: str, limit: int = NAME_MAX) -> str:
    """``path`` with every component of more than ``limit`` bytes shortened to
    its first bytes plus ``_`` and 12 hex digits of its SHA-1."""
    parts = []
    for part in path.split(os.sep):
        raw = part.encode()
        if len(raw) > limit:
            digest = hashlib.sha1(raw).hexdigest()[:12]
            head = raw[: limit - 13].decode(errors="ignore")
            part = f"{head}_{digest}"
        parts.append(part)
    return os.sep.join(parts)


def hydra_value(text: str) -> str:
    """``text`` as a quoted Hydra override value (commas, '=' and spaces kept)."""
    return "'" + text.replace("\\", "\\\\").replace("'", "\\'") + "'"


def claim(path: str, key: str, refuse_finished: bool = True) -> Path:
    """Create ``path``, lock it for this process and return it; ConfigError
    naming ``key`` if it cannot be created or written, another run holds it,
    or (``refuse_finished``) it already holds a finished run."""
    directory, handle = _lock(path, key, refuse_finished)
    _held.append(handle)
    return directory


@contextlib.contextmanager
def claimed(path: str, key: str, refuse_finished: bool = True):
    """:func:`claim` for the ``with`` block only (a save from the Python
    API): the directory is unlocked when the block ends."""
    directory, handle = _lock(path, key, refuse_finished)
    try:
        yield directory
    finally:
        try:
            fcntl.flock(handle, fcntl.LOCK_UN)
        finally:
            handle.close()


def _lock(path: str, key: str, refuse_finished: bool):
    directory = Path(path)
    if directory.exists() and not directory.is_dir():
        raise ConfigError(f"{key}: {path} exists and is not a directory")
    try:
        directory.mkdir(parents=True, exist_ok=True)
        handle = open(directory / LOCK_FILE, "a")
    except OSError as exc:
        raise ConfigError(f"{key}: cannot create or write {path} ({exc.strerror or exc})") from None
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        handle.close()
        if exc.errno in (errno.EAGAIN, errno.EACCES):
            raise ConfigError(f"{key}: another run is writing into {path}; wait for it or choose "
                              "another directory") from None
        raise ConfigError(f"{key}: cannot lock {path} ({exc.strerror or exc})") from None
    if refuse_finished and (directory / "metrics.json").exists():
        fcntl.flock(handle, fcntl.LOCK_UN)
        handle.close()
        raise ConfigError(f"{key}: {path} already holds a finished run (metrics.json); remove it or "
                          "choose another directory")
    return directory, handle


def release_claims() -> None:
    """Unlock and close every directory this process claimed (what its exit
    does; for a process that runs several commands, as the tests do)."""
    while _held:
        handle = _held.pop()
        try:
            fcntl.flock(handle, fcntl.LOCK_UN)
        finally:
            handle.close()
