"""Real-time options of a wall-clock loop (``hal.realtime``), Linux.

==============  ==================================================  ==========================
key             what                                                refused when
==============  ==================================================  ==========================
priority        SCHED_FIFO at this priority (1..99) for the         no CAP_SYS_NICE and no
                process, ``os.sched_setscheduler``                  rtprio limit (ulimit -r)
cpu             pin the process to one CPU, ``os.sched_setaffinity``  the CPU is not ours
lock_memory     ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page     RLIMIT_MEMLOCK too small,
                faults in the loop                                  no CAP_IPC_LOCK
==============  ==================================================  ==========================

:func:`check` tries each asked-for option and undoes it (lowering a
priority, widening an affinity and munlockall are always permitted), so a
run the OS would refuse is refused before it starts, in one line naming the
key. :func:`realtime` applies them for the loop and restores the previous
settings after; what it applied goes into the ``loop`` object of
metrics.json.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import dataclasses
import os
from typing import Iterator, Optional

from cpsmc.common.errors import ConfigError

MCL_CURRENT, MCL_FUTURE = 1, 2


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def _set_fifo(priority: int) -> tuple:
    """SCHED_FIFO at ``priority``; returns what to restore."""
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    return before


def _restore_scheduler(before: tuple) -> None:
    os.sched_setscheduler(0, before[0], os.sched_param(before[1]))


def _mlockall() -> None:
    if _libc().mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def _munlockall() -> None:
    _libc().munlockall()


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


@dataclasses.dataclass(frozen=True)
class RealtimeOptions:
    """Real-time options of a wall-clock loop: priority: SCHED_FIFO priority
    1..99 (None: the normal scheduler); cpu: pin the loop's process to this CPU
    (None: any); lock_memory: mlockall (no page faults). The schema of
    ``hal.realtime`` is made from these fields; :func:`check` and
    :func:`realtime` take it or anything with these attributes (the typed
    ``hal.realtime``)."""

    priority: Optional[int] = None
    cpu: Optional[int] = None
    lock_memory: bool = False


def check(options=None, prefix: str = "hal.realtime") -> None:
    """Refuse, in one line, an option this OS or user may not have
    (``options``: a :class:`RealtimeOptions` or the typed ``hal.realtime``;
    None: none asked)."""
    options = RealtimeOptions() if options is None else options
    priority, cpu = options.priority, options.cpu
    if priority is not None:
        if not (isinstance(priority, int) and not isinstance(priority, bool)):
            raise ConfigError(f"{prefix}.priority: must be an integer 1..99 or null, got {priority!r}")
        low, high = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        if not low <= priority <= high:
            raise ConfigError(f"{prefix}.priority: must be {low}..{high} (SCHED_FIFO) or null, got {priority}")
        try:
            _restore_scheduler(_set_fifo(priority))
        except OSError as exc:
            raise ConfigError(f"{prefix}.priority: SCHED_FIFO is not permitted here ({_why(exc)}): it needs "
                              "CAP_SYS_NICE or an rtprio limit (ulimit -r); use null") from None
    if cpu is not None:
        allowed = sorted(os.sched_getaffinity(0))
        if not (isinstance(cpu, int) and not isinstance(cpu, bool) and cpu in allowed):
            raise ConfigError(f"{prefix}.cpu: must be one of this process's CPUs {allowed} or null, got {cpu!r}")
    if options.lock_memory:
        try:
            _mlockall()
        except OSError as exc:
            raise ConfigError(f"{prefix}.lock_memory: mlockall is not permitted here ({_why(exc)}): "
                              "raise RLIMIT_MEMLOCK (ulimit -l) or use false") from None
        _munlockall()


@contextlib.contextmanager
def realtime(options=None) -> Iterator[dict]:
    """Apply the options for the block (as :func:`check` takes them); yields
    what was applied."""
    options = RealtimeOptions() if options is None else options
    applied = {"priority": None, "cpu": None, "lock_memory": False}
    undo = []
    try:
        if options.cpu is not None:
            before = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {options.cpu})
            undo.append(lambda: os.sched_setaffinity(0, before))
            applied["cpu"] = options.cpu
        if options.lock_memory:
            _mlockall()
            undo.append(_munlockall)
            applied["lock_memory"] = True
        if options.priority is not None:
            before_sched = _set_fifo(options.priority)
            undo.append(lambda: _restore_scheduler(before_sched))
            applied["priority"] = options.priority
        yield applied
    finally:
        for step in reversed(undo):
            with contextlib.suppress(OSError):
                step()
