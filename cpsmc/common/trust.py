"""Directories cpsmc reads back what it wrote before: who may write them.

The results store, the compiled-kernel cache and the ``unix_datagram`` bus
directory hold files that cpsmc later trusts (results it reuses, modules it
imports, sockets it sends commands to). Such a directory must be a real
directory (not a symlink) owned by this user and writable by nobody else;
cpsmc creates its own with mode 0700. Anything else could have been planted
by another local user.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Optional


def private_dir_problem(path: str | Path, create: bool = False) -> Optional[str]:
    """What makes ``path`` untrustworthy as a private directory, or None if it
    is one (or does not exist and ``create`` is false). With ``create`` a
    missing directory is made, mode 0700 (missing parents get the umask's
    mode; only the directory itself is checked)."""
    path = Path(path)
    if create:
        try:
            path.mkdir(mode=0o700, parents=True)
        except FileExistsError:
            pass
        except OSError as exc:
            return f"cannot create {path}: {exc.strerror or exc}"
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    except NotADirectoryError:
        return f"{path} cannot be made: a part of its path is a file"
    if not stat.S_ISDIR(st.st_mode):
        return f"{path} is not a directory (a symlink or a file)"
    if st.st_uid != os.geteuid():
        return f"{path} belongs to uid {st.st_uid}, not to this user ({os.geteuid()})"
    if st.st_mode & 0o022:
        return f"{path} is writable by group or others (mode {stat.S_IMODE(st.st_mode):o}); chmod 700 it"
    return None


def require_private_dir(path: str | Path) -> None:
    """Create ``path`` if missing (mode 0700) and make sure it is a private
    directory (:func:`private_dir_problem`); OSError saying why not."""
    problem = private_dir_problem(path, create=True)
    if problem is not None:
        raise OSError(problem)
