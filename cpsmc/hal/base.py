"""The hardware abstraction layer the control loop talks to.

One base class per device kind does the shared work (limits, timestamps,
statistics) in its public method; a backend overrides one small hook, as
python-can's ``BusABC`` does:

===========  ======================  =========================================
device       public method           backend hook
===========  ======================  =========================================
Motor        ``command(volts)``      ``_write(volts)``: clamped to ±V_max,
                                     one voltage per driven axle (V)
Encoder      ``read()``              ``_read()`` → EncoderReading or None
Imu          ``read()``              ``_read()`` → ImuReading or None
Clock        ``now()``, ``sleep_until(t)``: monotonic seconds (SimClock:
             simulated seconds, sleeping jumps)
===========  ======================  =========================================

A cart backend (:mod:`cpsmc.hal.interface`) is made of a Motor, an Encoder
and an Imu: :mod:`cpsmc.hal.sim` (a plant, its simulated sensors) and
:mod:`cpsmc.hal.can.cart` (frames of ``hil/cart.dbc`` over any python-can bus).
"""

from __future__ import annotations

import abc
import collections
import math
import time
from typing import Optional

import numpy as np

from cpsmc.common.checks import positive
from cpsmc.hal.sensors import EncoderReading, ImuReading


class Device(abc.ABC):
    """Shared statistics of a device: ``stats`` counts events by name."""

    def __init__(self, name: str):
        self.name = name
        self.stats: collections.Counter = collections.Counter()


class Motor(Device):
    """Command per driven axle (V; N for a simulated force actuator), clamped
    to ±V_max (math.inf: no clamp)."""

    #: A non-finite command is replaced by zero (never send NaN to a motor).
    #: A simulated force actuator passes it on, so that the plant reports the
    #: divergence exactly as the fused engine does.
    zero_non_finite = True

    def __init__(self, name: str, n_axles: int, V_max: float):
        super().__init__(name)
        self.n_axles = n_axles
        self.V_max = V_max if V_max == math.inf else positive("V_max", V_max)
        self.last = np.zeros(n_axles)
        self.last_t: Optional[float] = None

    def command(self, volts, t: Optional[float] = None) -> np.ndarray:
        """Send clamped voltages (V); returns what was sent."""
        v = np.asarray(volts, dtype=float).reshape(self.n_axles)
        if not np.isfinite(v).all():  # (the array's own methods: this runs every control period)
            self.stats["non_finite"] += 1
            if self.zero_non_finite:
                v = np.zeros(self.n_axles)
        clamped = v.clip(-self.V_max, self.V_max)
        self.stats["clamped"] += int((clamped != v).sum())
        self.stats["commands"] += 1
        self.t_command = t
        self._write(clamped)
        self.last, self.last_t = clamped, t
        return clamped

    def stop(self, t: Optional[float] = None) -> None:
        """Motors to zero."""
        self.command(np.zeros(self.n_axles), t)

    @abc.abstractmethod
    def _write(self, volts: np.ndarray) -> None:
        """Deliver the (already clamped) voltages."""


class _Sensor(Device):
    """Latest reading and its age."""

    def __init__(self, name: str):
        super().__init__(name)
        self.latest = None
        self.latest_rx: Optional[float] = None  # receive time on the loop's clock (s)

    def read(self, now: Optional[float] = None):
        reading = self._read()
        if reading is not None:
            self.latest = reading
            self.latest_rx = now if now is not None else reading.t
            self.stats["readings"] += 1
        return self.latest

    def age(self, now: float) -> float:
        """Seconds since the latest reading arrived (inf if none yet)."""
        return math.inf if self.latest_rx is None else now - self.latest_rx

    @abc.abstractmethod
    def _read(self):
        """The newest reading not yet returned, or None."""


class Encoder(_Sensor):
    def read(self, now: Optional[float] = None) -> Optional[EncoderReading]:
        return super().read(now)


class Imu(_Sensor):
    def read(self, now: Optional[float] = None) -> Optional[ImuReading]:
        return super().read(now)


class SimClock:
    """Simulated time: ``sleep_until`` jumps there at once. A loop driven by it
    runs as fast as the machine goes and is deterministic."""

    kind = "sim"

    def __init__(self, t: float = 0.0):
        self.t = t

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> float:
        if t > self.t:
            self.t = t
        return self.t


class Clock:
    """Monotonic wall clock with a precise ``sleep_until`` (sleep, then spin
    the last ``spin_s`` seconds: time.sleep alone wakes late by the
    scheduler's latency)."""

    kind = "wall"

    def __init__(self, spin_s: float = 0.0003):
        self.spin_s = spin_s

    @staticmethod
    def now() -> float:
        return time.perf_counter()

    def sleep_until(self, t: float) -> float:
        """Block until ``t``; returns the wake-up time."""
        remaining = t - time.perf_counter()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while (now := time.perf_counter()) < t:
            pass
        return now
