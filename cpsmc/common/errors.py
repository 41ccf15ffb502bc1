"""Errors for people: one line that starts with the config key."""

from __future__ import annotations

import re


class ConfigError(ValueError):
    """A bad config value; the message is one line starting with the key."""


def one_line(exc: BaseException) -> str:
    """A one-line, key-first description of a config error."""
    from hydra.errors import MissingConfigException, OverrideParseException
    from omegaconf.errors import OmegaConfBaseException

    if isinstance(exc, ConfigError):
        return str(exc)
    if isinstance(exc, MissingConfigException):
        text = str(exc)
        found = re.search(r"Could not find '([^']+)'", text)
        options = [o for o in (getattr(exc, "options", None) or []) if not o.endswith("_schema")]
        if found and "/" in found.group(1):
            from cpsmc.common.registry import why_missing

            group, name = found.group(1).rsplit("/", 1)
            why = why_missing(group, name)
            if why:
                return f"{group}: no option {name!r}: its plug-in is installed but {why}"
            return f"{group}: no option {name!r} (available: {', '.join(options) or 'none'})"
        return text.splitlines()[0]
    if isinstance(exc, OverrideParseException):
        return f"override syntax: {str(exc).splitlines()[0]}"
    chain = []
    cur: BaseException | None = exc
    while cur is not None and len(chain) < 10:
        chain.append(cur)
        cur = cur.__cause__ or cur.__context__
    for err in chain:
        key = getattr(err, "full_key", None)
        msg = getattr(err, "msg", None)
        if isinstance(err, OmegaConfBaseException) and key and msg:
            first = msg.splitlines()[0]
            if "not in" in first or "Missing key" in first:
                return f"{key}: unknown key"
            return f"{key}: {first}"
    text = str(exc)
    found = re.search(r"Could not override '([^']+)'", text)
    if found:
        return f"{found.group(1)}: unknown key (see the schema in cpsmc/config/compose.py)"
    return first_line(exc)


def first_line(exc: BaseException) -> str:
    """An exception's first non-empty line of text, else its type's name."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return lines[0] if lines else type(exc).__name__


def refuse_output(option: str, path, kind: str) -> None:
    """End a ``python -m cpsmc.*`` command whose output ``path`` (given as
    ``option``) cannot be what it must be, in one line and exit code 2,
    before anything is written. ``kind``: ``"file"`` (a file in a directory
    that exists) or ``"directory"`` (one that exists, or whose parent does:
    only that last directory is ever created, never a chain of parents)."""
    import sys
    from pathlib import Path

    path = Path(path)
    problem = None
    if kind == "file":
        if path.is_dir():
            problem = "is a directory; give a file name"
        elif not path.parent.is_dir():
            problem = f"directory {path.parent} does not exist"
    elif path.exists() and not path.is_dir():
        problem = "exists and is not a directory"
    elif not path.exists() and not path.parent.is_dir():
        problem = f"directory {path.parent} does not exist (only the last directory of the path is created)"
    if problem:
        print(f"error: {option} {path}: {problem}", file=sys.stderr)
        sys.exit(2)
