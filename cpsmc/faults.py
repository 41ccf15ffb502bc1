"""Fault injection on the CAN link of a HIL run (``hal.fault``).

=================  ==================================================  ==============
kind               what happens (from ``start_s`` on)                  severity
=================  ==================================================  ==============
none               nothing                                             —
drop               each frame is lost with probability p                p (0..1)
latency            each frame arrives d ± d/4 late (jitter)             d (s)
duplicate          each frame arrives twice with probability p          p
reorder            a frame is held back behind the next with prob. p    p
corrupt            one random bit of the payload flips with prob. p     p
sensor_silent      the cart's encoder and IMU stop sending              —
sensor_stuck       the cart repeats its last sensor frames verbatim     —
motor_dead         the cart's motor driver stops: no torque, no status  —
controller_dead    the controller stops sending anything                —
=================  ==================================================  ==============

Link faults act on frames as each node *receives* them (both directions, once
each), through :class:`FaultyBus`, a wrapper with python-can's ``send``/``recv``.
Node faults are carried out by the node they hit. All randomness comes from
one seeded generator. What each fault should lead to is in the README's
reliability section; ``experiment=faults`` runs the matrix.
"""

from __future__ import annotations

import collections
import dataclasses
import heapq
import itertools
import math
import time
from typing import Optional

import can
import numpy as np

LINK_FAULTS = ("drop", "latency", "duplicate", "reorder", "corrupt")
NODE_FAULTS = ("sensor_silent", "sensor_stuck", "motor_dead", "controller_dead")
KINDS = ("none", *LINK_FAULTS, *NODE_FAULTS)


@dataclasses.dataclass(frozen=True)
class FaultSpec:
    kind: str = "none"
    severity: float = 0.0
    start_s: float = 1.0

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind: must be one of {list(KINDS)}, got {self.kind!r}")
        if not (isinstance(self.severity, (int, float)) and math.isfinite(self.severity) and self.severity >= 0):
            raise ValueError(f"severity: must be a finite number >= 0, got {self.severity!r}")
        if self.kind in ("drop", "duplicate", "reorder", "corrupt") and self.severity > 1:
            raise ValueError(f"severity: a probability for {self.kind}, must be <= 1, got {self.severity!r}")
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise ValueError(f"start_s: must be a finite number >= 0, got {self.start_s!r}")

    @property
    def active_on_link(self) -> bool:
        return self.kind in LINK_FAULTS and self.severity > 0


class FaultyBus:
    """A python-can bus whose *received* frames suffer ``spec`` after
    ``t_start`` (set by :meth:`arm`). Counts what it did in :attr:`stats`."""

    def __init__(self, bus: can.BusABC, spec: FaultSpec, rng: np.random.Generator, clock=time.perf_counter):
        self.bus, self.spec, self.rng, self.clock = bus, spec, rng, clock
        self.t_start: Optional[float] = None
        self.stats: collections.Counter = collections.Counter()
        self._held: list = []  # heap of (due time, tie, message)
        self._tie = itertools.count()

    def arm(self, t_run_start: float) -> None:
        """Start the fault ``spec.start_s`` after ``t_run_start`` (clock time)."""
        self.t_start = t_run_start + self.spec.start_s

    def _active(self, now: float) -> bool:
        return self.t_start is not None and now >= self.t_start and self.spec.active_on_link

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        self.bus.send(msg, timeout)

    def _intake(self, msg: can.Message, now: float) -> None:
        spec, rng = self.spec, self.rng
        if not self._active(now):
            heapq.heappush(self._held, (now, next(self._tie), msg))
            return
        p = spec.severity
        kind = spec.kind
        if kind == "drop" and rng.random() < p:
            self.stats["dropped"] += 1
            return
        due = now
        if kind == "latency":
            due = now + spec.severity * (1.0 + rng.uniform(-0.25, 0.25))
            self.stats["delayed"] += 1
        elif kind == "corrupt" and rng.random() < p and len(msg.data):
            data = bytearray(msg.data)
            bit = int(rng.integers(len(data) * 8))
            data[bit // 8] ^= 1 << (bit % 8)
            msg = can.Message(arbitration_id=msg.arbitration_id, data=bytes(data),
                              is_extended_id=msg.is_extended_id, timestamp=msg.timestamp)
            self.stats["corrupted"] += 1
        elif kind == "reorder" and rng.random() < p:
            due = now + 0.0005  # the next frame overtakes it
            self.stats["reordered"] += 1
        heapq.heappush(self._held, (due, next(self._tie), msg))
        if kind == "duplicate" and rng.random() < p:
            heapq.heappush(self._held, (due, next(self._tie), msg))
            self.stats["duplicated"] += 1

    def recv(self, timeout: Optional[float] = None) -> Optional[can.Message]:
        deadline = self.clock() + (timeout or 0.0)
        while True:
            msg = self.bus.recv(0.0)
            while msg is not None:
                self._intake(msg, self.clock())
                msg = self.bus.recv(0.0)
            now = self.clock()
            if self._held and self._held[0][0] <= now:
                return heapq.heappop(self._held)[2]
            wait = deadline - now
            if wait <= 0:
                return None
            if self._held:
                wait = min(wait, self._held[0][0] - now)
            msg = self.bus.recv(max(0.0, wait))
            if msg is not None:
                self._intake(msg, self.clock())

    def shutdown(self) -> None:
        self.bus.shutdown()
