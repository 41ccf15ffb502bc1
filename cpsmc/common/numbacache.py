"""numba's disk cache only in a directory nobody else may write.

numba loads compiled code from its cache directory (``NUMBA_CACHE_DIR``, or
``cache_dir`` of a ``.numba_config.yaml`` in the working directory): a file
another local user planted there would run as this user. So before any of
cpsmc's kernels is defined (:func:`guard` runs when cpsmc is first imported)
that directory must be private (:func:`cpsmc.common.trust.private_dir_problem`).
If it is not, and numba is not imported yet, numba's cache moves to a
private directory of cpsmc's (``<kernel cache>/numba``), said in one warning;
if numba already runs with it, cpsmc refuses to load (RuntimeError).
"""

from __future__ import annotations

import sys
import tempfile
import warnings

from cpsmc.common import settings
from cpsmc.common.trust import private_dir_problem, require_private_dir


def guard() -> None:
    """Make sure numba caches cpsmc's kernels only in a private directory (see the module)."""
    where, source = settings.numba_cache_dir()
    problem = private_dir_problem(where) if where else None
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
    warnings.warn(f"{source}: numba's cache {problem}: cpsmc's kernels are cached in {private} instead",
                  stacklevel=2)
