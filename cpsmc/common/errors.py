"""Errors for people: one line that starts with the config key."""

from __future__ import annotations

class ConfigError(ValueError):
    """A bad config value; the message is one line starting with the key."""


def first_line(exc: BaseException) -> str:
    """An exception's first non-empty line of text, else its type's name; for
    a YAML error (its first line is only its context, "while parsing a flow
    sequence"), the file, line, column and problem."""
    mark = getattr(exc, "problem_mark", None)
    if mark is not None and getattr(exc, "problem", None):  # (yaml.MarkedYAMLError)
        where = f"{mark.name}, line {mark.line + 1}, column {mark.column + 1}"
        context = getattr(exc, "context", None)
        return f"{where}: {exc.problem}" + (f" ({context})" if context else "")
    if isinstance(exc, UnicodeDecodeError):
        return f"not UTF-8 text ({exc})"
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
