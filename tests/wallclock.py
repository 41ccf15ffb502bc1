"""What the wall-clock tests share: how a machine stall is recognised, and
the one rerun it allows.

A wall-clock run (HIL, live view, a cart on the wall clock) shares the cores
with the other test workers. When the machine does not run the loop for a
period or more, the loop says so itself: it wakes a period late
(``jitter_max_s`` > Ts) or skips periods (``skipped_periods``). Such a run
may end for that reason alone (the data went stale through no fault of the
software), so it runs once more, with the same assertions; a second failure
fails the test. Each rerun is a :class:`StallRerun` warning in pytest's summary.
"""

from __future__ import annotations

import os
import warnings
from typing import Callable, Optional, TypeVar

R = TypeVar("R")


class StallRerun(UserWarning):
    """A wall-clock test ran once more because the machine stalled its first
    run. Each says which test, which check saw the stall and its figures, so
    pytest's warnings summary lists every rerun of a test run."""


#: The ``loop`` counts a stall shows in (:func:`stalled`, :func:`cart_stalled`); a
#: rerun's warning gives those that are not zero, with the period and a late wake.
_STALL_COUNTS = ("skipped_periods", "missed_deadlines", "stale_periods", "sync_retries")


def steal_s() -> Optional[float]:
    """CPU time the hypervisor took from this virtual machine since boot (s,
    summed over its CPUs: /proc/stat's steal), None where the kernel does not say."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _report_rerun(loop: dict, by_loop: bool, stolen_s: Optional[float]) -> None:
    """A :class:`StallRerun` for the test now running: always shown, never an
    error (a ``-W error`` run still gets its one rerun). ``stolen_s``: the
    steal time during the first run (all CPUs), a stall the machine's host caused."""
    test = os.environ.get("PYTEST_CURRENT_TEST", "?").rsplit(" ", 1)[0]
    figures = {key: loop[key] for key in _STALL_COUNTS if loop.get(key)}
    if woke_a_period_late(loop):
        figures["jitter_max_s"] = loop["jitter_max_s"]
    if figures:
        figures["period_s"] = _period_s(loop)
    if stolen_s is not None and stolen_s >= 0.0005:  # (a counter that went back is no steal)
        figures["steal_s"] = round(stolen_s, 3)
    seen_by = "its loop" if by_loop else "the test's own measure"
    with warnings.catch_warnings():
        warnings.simplefilter("always", StallRerun)
        warnings.warn(StallRerun(f"{test}: run once more after a stall seen by {seen_by}: {figures}"),
                      stacklevel=3)


def _period_s(loop: dict) -> float:
    """The loop's period (s); 0.01, the HIL runs' 100 Hz, where it gives none."""
    return loop.get("period_s") or 0.01


def woke_a_period_late(loop: dict) -> bool:
    """The run's loop woke more than one period late at least once."""
    return (loop.get("jitter_max_s") or 0.0) > _period_s(loop)


def stalled(loop: dict) -> bool:
    """The run's ``loop`` object says the machine stalled it: it woke more
    than one period late at least once, slept through whole periods, or sent
    a period's command after that period had ended (a missed deadline)."""
    return bool(woke_a_period_late(loop) or loop.get("skipped_periods") or loop.get("missed_deadlines"))


def cart_stalled(loop: dict, cart) -> bool:
    """The run's virtual cart, in a process of its own on a link with no
    fault injected, was not run on time, as the two ends measured it: its
    physics fell more than 50 ms behind (``cart.overruns``, a
    :class:`CartReport`), or its readings of a period came late or not at
    all (``stale_periods``, ``sync_retries``: on such a link nothing else
    delays them). Not for a run that injects faults or floods the bus, where
    late readings are what is tested."""
    return bool((cart is not None and cart.overruns) or loop.get("stale_periods") or loop.get("sync_retries"))


def stopped_for(metrics: dict, reason: str) -> bool:
    """A run's ``metrics`` say it stopped for ``reason`` (its ``abort_reason`` starts so)."""
    return (metrics.get("abort_reason") or "").startswith(reason)


def once_more_after_a_stall(run: Callable[[int], R], good: Callable[[R], bool],
                            loop: Callable[[R], Optional[dict]],
                            starved: Callable[[R], bool] = lambda result: False) -> R:
    """``run(0)``; if its result is not ``good`` and ``loop(result)`` (a run's
    ``loop`` object, None where no loop reported) shows a machine stall (or
    ``starved(result)``, a stall the test measured itself, e.g. a load thread
    behind its own schedule), ``run(1)`` once and return that (asserted like
    the first); the rerun is a :class:`StallRerun` warning."""
    before = steal_s()
    result = run(0)
    if not good(result):
        after = steal_s()
        figures = loop(result) or {}
        by_loop = stalled(figures)
        if by_loop or starved(result):
            _report_rerun(figures, by_loop, None if before is None or after is None else after - before)
            result = run(1)
    return result


def run_hil(exp, **kwargs):
    """A hal=can session (:func:`cpsmc.engine.session.run_session`): (its
    metrics, their ``loop`` object, the report of the run's own virtual cart or None)."""
    from cpsmc.engine.session import run_session

    session = run_session(exp, **kwargs)
    return session.metrics, session.metrics["loop"], session.backend.cart_report
