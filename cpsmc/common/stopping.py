"""SIGINT and SIGTERM as a request to stop, for the whole process.

The first signal is recorded (:func:`received`) and never interrupts Python:
the running job (a single run, a sweep's job, a Monte Carlo chunk) ends at
its next check as ``aborted`` with its log finalised, no further job starts,
the sweep's report is written for what exists and marked incomplete, and the
command exits with 128 + the signal's number (:func:`exit_status`).
Handlers can only be installed from the main thread; elsewhere (a launcher's
worker thread) nothing is installed and the process keeps its own handling.
"""

from __future__ import annotations

import signal
from contextlib import contextmanager
from typing import Optional

_received: dict = {"name": None, "number": None}
_installed = {"count": 0, "previous": {}}


def _handler(signum, frame) -> None:
    if _received["name"] is None:
        _received["name"] = signal.Signals(signum).name
        _received["number"] = int(signum)


def received() -> Optional[str]:
    """The name of the first SIGINT/SIGTERM received ("SIGTERM"), or None."""
    return _received["name"]


def exit_status() -> Optional[int]:
    """128 + the signal's number once one was received, else None."""
    return None if _received["number"] is None else 128 + _received["number"]


def reset() -> None:
    """Forget a received signal (tests; a new command in the same process)."""
    _received["name"] = _received["number"] = None


@contextmanager
def handling():
    """Record SIGINT/SIGTERM while inside (nested uses share the handlers)."""
    if _installed["count"] == 0:
        previous = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                previous[sig] = signal.signal(sig, _handler)
            except ValueError:  # not the main thread: leave the process's handling alone
                pass
        _installed["previous"] = previous
    _installed["count"] += 1
    try:
        yield
    finally:
        _installed["count"] -= 1
        if _installed["count"] == 0:
            for sig, old in _installed["previous"].items():
                signal.signal(sig, old)
            _installed["previous"] = {}
