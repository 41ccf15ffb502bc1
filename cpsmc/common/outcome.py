"""A command's failure that is not an exception: the exit status a sweep ends with.

A sweep keeps going when one of its jobs fails (the job is a row of the table
with its error) and Hydra calls the report from a callback whose exceptions it
turns into warnings. So whatever decides that the *command* failed (the report
could not be written; not one job produced a result) records it here, and the
command line exits with it after Hydra returns (:func:`cpsmc.app.cli.main`).
Nothing is recorded by a library call (``cpsmc.run``, ``cpsmc.load_sweep``):
only the command line reads it.
"""

from __future__ import annotations

from typing import Optional

_failure: dict = {"status": None}


def fail(status: int = 1) -> None:
    """Record that the command failed, with exit status ``status`` (whoever
    records it has said why on stderr; the first failure is kept)."""
    if _failure["status"] is None:
        _failure["status"] = int(status)


def exit_status() -> Optional[int]:
    """The recorded failure's exit status, or None."""
    return _failure["status"]


def reset() -> None:
    """Forget a recorded failure (a new command in the same process)."""
    _failure["status"] = None
