"""The motor driver's state machine, one for every simulated cart: the simulated
cart of ``hal=sim`` (:class:`cpsmc.hal.sim.SimCart`) and the virtual cart on
the CAN bus (:class:`cpsmc.hal.can.virtual_cart.VirtualCart`).

=========================  ==========================================================
from → to                  when
=========================  ==========================================================
Off → Running              a valid command arrives (:meth:`MotorDriver.command`)
Watchdog → Running         a valid command arrives
Running → Watchdog         no valid command for ``watchdog_s``
                           (:meth:`MotorDriver.trip_watchdog`)
Running → Off              the session ends (:meth:`MotorDriver.switch_off`)
any → EmergencyStop        an emergency stop (:meth:`MotorDriver.latch`): latched,
                           commands ignored, until :meth:`MotorDriver.release`
                           (a new session), which also clears a Watchdog
=========================  ==========================================================

The driver holds the state, the reason of a latched stop and the events (clock
time s, what happened); each cart decides *when* (the simulated cart at the
physics step the watchdog trips, the virtual cart at its next period) and turns
the state into force or volts.
"""

from __future__ import annotations

from typing import Optional

from cpsmc.hal.interface import CartState

OFF, RUNNING, WATCHDOG, ESTOP = (int(s) for s in (CartState.Off, CartState.Running, CartState.Watchdog,
                                                   CartState.EmergencyStop))


class MotorDriver:
    """The state machine above; ``watchdog_s`` (s) is how long Running lasts
    without a valid command."""

    def __init__(self, watchdog_s: float, state: int = OFF):
        self.watchdog_s = watchdog_s
        self.state = state
        self.stop_reason: Optional[int] = None  # why a latched EmergencyStop is on (a StopReason code)
        self.last_command: Optional[float] = None  # clock time of the last valid command (s)
        self.events: list[tuple[float, str]] = []

    @property
    def running(self) -> bool:
        """True while the motors are powered."""
        return self.state == RUNNING

    def _set(self, state: int, t: float, why: str) -> None:
        if state != self.state:
            self.events.append((t, why))
        self.state = state

    def command(self, t: float) -> bool:
        """A valid command arrived at ``t``: True if the driver applies it
        (False while a stop is latched); Off or Watchdog become Running."""
        self.last_command = t
        if self.state == ESTOP:
            return False
        self._set(RUNNING, t, "running")
        return True

    def watchdog_expired(self, t: float) -> bool:
        """True when Running and no valid command came for more than ``watchdog_s`` by ``t``."""
        return self.state == RUNNING and (self.last_command is None or t - self.last_command > self.watchdog_s)

    def trip_watchdog(self, t: float) -> None:
        """The watchdog trips at ``t``: motors off until a valid command."""
        self._set(WATCHDOG, t, f"watchdog: no valid motor command for {self.watchdog_s * 1e3:.0f} ms")

    def latch(self, t: float, why: str, reason: Optional[int] = None) -> None:
        """An emergency stop at ``t``: motors off, latched until :meth:`release`."""
        self.stop_reason = reason
        self._set(ESTOP, t, why)

    def switch_off(self, t: float, why: Optional[str] = None) -> None:
        """The session ends at ``t``: a running driver goes Off (a latched stop
        stays); ``why``, if given, is the event said when it does."""
        if self.state == RUNNING:
            if why is not None:
                self.events.append((t, why))
            self.state = OFF

    def release(self) -> None:
        """A new session: a latched stop or a tripped watchdog is released (Off),
        and the watchdog waits for that session's first command."""
        if self.state in (ESTOP, WATCHDOG):
            self.state, self.stop_reason = OFF, None
        self.last_command = None
