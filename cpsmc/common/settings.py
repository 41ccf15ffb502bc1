"""The environment variables cpsmc reads: all of them, and only here.

Each is read when it is needed (not at import), so a test or a script that
sets one before a call sees it take effect.

===================  ===========================================================
variable             what it changes
===================  ===========================================================
``CPSMC_DEBUG``      set to anything: a refused config or a failed run shows its
                     Python traceback instead of its one-line error
``CPSMC_CACHE_DIR``  the directory of the compiled per-law kernels
                     (:mod:`cpsmc.numerics.lawkernels`); it must be this user's and
                     private, or it is not used
``XDG_CACHE_HOME``   without ``CPSMC_CACHE_DIR``: that directory is
                     ``$XDG_CACHE_HOME/cpsmc`` (else ``~/.cache/cpsmc``)
``XDG_RUNTIME_DIR``  the ``unix_datagram`` bus keeps its channels in
                     ``$XDG_RUNTIME_DIR/cpsmc-can`` when that directory is this
                     user's (else in the temporary directory, per user)
===================  ===========================================================

``NUMBA_CACHE_DIR`` (or ``cache_dir`` in a ``.numba_config.yaml`` of the
working directory) is numba's cache; it must be this user's and private, or
cpsmc moves numba's cache to ``<kernel cache>/numba`` (by setting
``NUMBA_CACHE_DIR`` for this process, :mod:`cpsmc.common.numbacache`). numba's
other variables (``NUMBA_NUM_THREADS``, …) are numba's: cpsmc passes them
through untouched.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional


def debug() -> bool:
    """``CPSMC_DEBUG``: tracebacks instead of one-line errors."""
    return bool(os.environ.get("CPSMC_DEBUG"))


def kernel_cache_dir() -> Path:
    """``CPSMC_CACHE_DIR``, else ``$XDG_CACHE_HOME/cpsmc``, else ``~/.cache/cpsmc``."""
    root = os.environ.get("CPSMC_CACHE_DIR")
    if root:
        return Path(root)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "cpsmc"


def runtime_dir() -> Optional[str]:
    """``XDG_RUNTIME_DIR``, or None when it is not set."""
    return os.environ.get("XDG_RUNTIME_DIR") or None


#: numba's config file, read by numba from the working directory.
NUMBA_CONFIG_FILE = ".numba_config.yaml"


def numba_cache_dir() -> tuple[Optional[str], str]:
    """The directory numba will cache compiled code in when one is named, and
    what named it: (``NUMBA_CACHE_DIR``'s value, "NUMBA_CACHE_DIR"), else
    (``cache_dir`` of ``.numba_config.yaml`` here, that file), else (None, "")."""
    where = os.environ.get("NUMBA_CACHE_DIR")
    if where:
        return where, "NUMBA_CACHE_DIR"
    if os.path.isfile(NUMBA_CONFIG_FILE):
        import yaml

        try:
            with open(NUMBA_CONFIG_FILE) as f:
                found = (yaml.safe_load(f) or {}).get("cache_dir")
        except (OSError, yaml.YAMLError, AttributeError):
            found = None
        if found:
            return str(found), os.path.abspath(NUMBA_CONFIG_FILE)
    return None, ""


def numba_user_cache_dir() -> Path:
    """numba's own user-wide cache (where it caches code whose source folder it
    cannot write): ``$XDG_CACHE_HOME/numba``, else ``~/.cache/numba``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "numba"


def use_numba_cache_dir(path) -> None:
    """numba caches in ``path`` from now on, in this process and its children."""
    os.environ["NUMBA_CACHE_DIR"] = str(path)
