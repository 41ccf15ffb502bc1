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

numba's own variables (``NUMBA_NUM_THREADS``, ``NUMBA_CACHE_DIR``, …) are
numba's: cpsmc passes them through untouched.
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
