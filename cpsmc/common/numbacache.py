"""numba's disk cache only in a directory nobody else may write.

numba loads compiled code from its cache directory (``NUMBA_CACHE_DIR``, or
``cache_dir`` of a ``.numba_config.yaml`` in the working directory): a file
another local user planted there would run as this user. So before any of
cpsmc's kernels is defined (:func:`guard` runs when cpsmc is first imported)
that directory must be private (:func:`cpsmc.common.trust.private_dir_problem`).
If it is not, and numba is not imported yet, numba's cache moves to a
private directory of cpsmc's (``<kernel cache>/numba``), said in one warning;
if numba already runs with it, cpsmc refuses to load (RuntimeError).

With no cache directory named, numba caches a module's kernels beside its
source (``__pycache__``), or in its own user-wide cache where it cannot write
there (:func:`default_cache_problem`). Where either is not private, the
cache moves the same way, without a warning (nothing the user chose is
overridden; only where the kernels are cached changes).
"""

from __future__ import annotations

import sys
import tempfile
import warnings
from pathlib import Path
from typing import Optional

from cpsmc.common import settings
from cpsmc.common.trust import private_dir_problem, require_private_dir


#: cpsmc's folders whose modules define kernels numba caches (``cache=True``) beside their source.
CACHED_KERNEL_FOLDERS = ("numerics", "io")


def default_cache_problem(package: Path) -> Optional[str]:
    """What is wrong with where numba may cache the kernels of ``package``'s
    :data:`CACHED_KERNEL_FOLDERS` when no cache directory is named (None if
    nothing). Both places are checked, whichever numba picks (it takes a
    folder's ``__pycache__`` if it can create or write it, else its
    user-wide cache, :func:`cpsmc.common.settings.numba_user_cache_dir`)."""
    for where in [*(package / name / "__pycache__" for name in CACHED_KERNEL_FOLDERS),
                  settings.numba_user_cache_dir()]:
        problem = private_dir_problem(where)
        if problem is not None:
            return problem
    return None


def guard() -> None:
    """Make sure numba caches cpsmc's kernels only in a private directory (see the module)."""
    where, source = settings.numba_cache_dir()
    if where:
        problem = private_dir_problem(where)
    else:
        problem = default_cache_problem(Path(__file__).resolve().parent.parent)
        source = "numba's default cache"
    if problem is None:
        return
    if "numba" in sys.modules:
        raise RuntimeError(f"{source}: numba's cache {problem}, and numba already runs with it: "
                           "cpsmc does not load compiled code from there (point it at a private directory)")
    try:
        private = settings.kernel_cache_dir() / "numba"
        require_private_dir(settings.kernel_cache_dir())
        require_private_dir(private)
    except OSError:
        private = tempfile.mkdtemp(prefix="cpsmc-numba-")  # (mode 0700, this process's own)
    settings.use_numba_cache_dir(private)
    if where:
        warnings.warn(f"{source}: numba's cache {problem}: cpsmc's kernels are cached in {private} instead",
                      stacklevel=2)
