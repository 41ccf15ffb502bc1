"""Where a run's own virtual cart runs (``hal=can`` with ``hal.virtual_cart=true``):
in a process of its own (the default), or as a thread of the controller's.

==========================  ===================================================
``hal.virtual_cart_process``  where the cart runs, and the bus between the two
==========================  ===================================================
true (default)              a child process forked from the controller's, on a
                            ``unix_datagram`` channel private to the run (a
                            fresh directory of mode 0700, removed at the end):
                            the cart has an interpreter of its own, so its
                            physics never holds the controller's GIL
false                       a thread of the controller's process, on
                            python-can's ``virtual`` bus: one interpreter lock
                            for the loop, the cart and the log writer
==========================  ===================================================

The child is forked, not spawned: it is a copy of the built experiment (plant,
sensors, compiled kernels), so it starts in milliseconds with no import and no
build, and its physics is the one the thread would run. It touches nothing of
the parent but its own bus end and its pipe: no log, no live view, no standard
stream (a lock another thread of the parent held at the fork is never needed),
and it ends with ``os._exit``, flushing nothing of the parent's. It ignores
Ctrl-C, which a terminal sends to both processes (the run stops it, after the
controller's safe stop); SIGTERM stops it, as a cart switched off (the
controller then finds it silent); and it stops when its pipe closes, so a
controller that is killed takes its cart with it.

Both hosts give the session the same three things: :meth:`arm` (the run's
clock start, for the cart's end of a link fault), :meth:`plant_state` (the true
pendulum now) and :meth:`stop`, which returns a :class:`CartReport` of what the
cart counted.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import shutil
import signal
import tempfile
import threading
from typing import Callable, Optional

import numpy as np

from cpsmc.hal.can.virtual_cart import VirtualCart

#: How long a stopping cart may take to serve its last frames and report (s).
STOP_TIMEOUT_S = 5.0


def fork_available() -> bool:
    """Whether this platform can fork (a cart process needs it)."""
    return "fork" in multiprocessing.get_all_start_methods()


@dataclasses.dataclass
class CartReport:
    """What a virtual cart counted in a run (the metrics' ``cart`` object and
    the fault outcome's evidence). Times are the link clock's (s, the
    machine's monotonic clock, the same in both processes)."""

    pid: int                            # the process the cart ran in
    events: list                        # (time s, what) of each change of state, session, fault
    rejected: dict                      # frames it refused, by reason
    saturated: dict                     # readings it encoded at a signal's limit, by signal
    state: int                          # the motor driver's state at the end (cpsmc.hal.driver)
    overruns: int                       # times its physics fell more than 50 ms behind
    faults: list                        # the first exception of each CartFault stop
    crash: Optional[str]                # an exception that stopped it outside its periods
    volts: list                         # the axle voltages at the end (V)
    link_stats: dict                    # what the cart's end of a link fault did, by kind

    @classmethod
    def lost(cls, pid: int, why: str) -> "CartReport":
        """The report of a cart process that ended without one (killed, crashed)."""
        return cls(pid, [], {}, {}, -1, 0, [], why, [0.0, 0.0], {})

    @classmethod
    def of(cls, cart: VirtualCart, faulty_buses=()) -> "CartReport":
        stats: dict = {}
        for bus in faulty_buses:
            for key, value in bus.stats.items():
                stats[key] = stats.get(key, 0) + value
        return cls(os.getpid(), list(cart.events), dict(cart.link.protocol.rejected),
                   dict(cart.link.protocol.saturated), int(cart.state), int(cart.overruns),
                   list(cart.faults), getattr(cart, "crash", None), [float(v) for v in cart.volts], stats)


#: What a host is made from: a function of the cart's bus end that returns the
#: cart and the buses of its end that inject a link fault.
MakeCart = Callable[[object], tuple[VirtualCart, list]]


class ThreadCart:
    """The cart as a daemon thread of this process (``hal.virtual_cart_process=false``)."""

    def __init__(self, bus, make: MakeCart):
        self.cart, self.faulty = make(bus)
        self.thread, self._stop = self.cart.start_thread()

    def arm(self, t0: float) -> None:
        for bus in self.faulty:
            bus.arm(t0)

    def plant_state(self) -> np.ndarray:
        return self.cart.plant.state.copy()

    def stop(self) -> CartReport:
        self._stop.set()
        self.thread.join(timeout=STOP_TIMEOUT_S)
        return CartReport.of(self.cart, self.faulty)


class CartProcess:
    """The cart in a forked child process on a private ``unix_datagram``
    channel (the default). :attr:`channel` is the directory both ends open."""

    def __init__(self, open_bus: Callable[[str], object], make: MakeCart, ready_timeout_s: float = 10.0):
        self.channel = tempfile.mkdtemp(prefix="cpsmc-cart-")  # mode 0700: this user's alone
        ctx = multiprocessing.get_context("fork")
        self._conn, child_end = ctx.Pipe()
        self.process = ctx.Process(target=_serve, args=(child_end, self._conn, open_bus, make, self.channel),
                                   name="cpsmc-virtual-cart", daemon=True)
        try:
            self.process.start()
            child_end.close()
            if not self._conn.poll(ready_timeout_s):
                raise RuntimeError(f"the virtual cart's process did not start within {ready_timeout_s:g} s")
            kind, detail = self._conn.recv()
            if kind != "ready":
                raise RuntimeError(f"the virtual cart's process failed to start: {detail}")
        except BaseException:
            self._end()
            raise

    def arm(self, t0: float) -> None:
        self._conn.send(("arm", t0))

    def plant_state(self) -> Optional[np.ndarray]:
        """The true state now; None from a cart process that has ended."""
        try:
            self._conn.send(("state", None))
            return self._reply("state")
        except (EOFError, OSError, TimeoutError):
            return None

    def stop(self) -> CartReport:
        """Stop serving and report (:meth:`CartReport.lost` for a process that ended before)."""
        try:
            self._conn.send(("stop", None))
            return self._reply("report")
        except (EOFError, OSError, TimeoutError):
            self._end()
            return CartReport.lost(self.process.pid, f"the cart's process ended early (exit code "
                                                     f"{self.process.exitcode})")
        finally:
            self._end()

    def _reply(self, expected: str):
        if not self._conn.poll(STOP_TIMEOUT_S):
            raise TimeoutError(f"the virtual cart's process did not answer within {STOP_TIMEOUT_S:g} s")
        kind, value = self._conn.recv()
        if kind != expected:
            raise EOFError(f"the virtual cart's process said {kind!r}, not {expected!r}")
        return value

    def _end(self) -> None:
        """The child gone (it has reported, or it is stopped) and the channel removed."""
        if self._conn.closed:
            return
        self._conn.close()  # a child still serving sees its pipe close and stops
        self.process.join(timeout=STOP_TIMEOUT_S)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        shutil.rmtree(self.channel, ignore_errors=True)


def _serve(conn, parent_end, open_bus: Callable[[str], object], make: MakeCart, channel: str) -> None:
    """The child: serve the bus until told to stop or the pipe closes, then report."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the controller's: it stops the run, the run the cart
    parent_end.close()  # (its copy from the fork): so the pipe closes when the controller goes
    try:
        bus = open_bus(channel)
        cart, faulty = make(bus)
    except BaseException as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())  # switched off: it stops serving

    def listen() -> None:
        try:
            while True:
                kind, value = conn.recv()
                if kind == "arm":
                    for fb in faulty:
                        fb.arm(value)
                elif kind == "state":
                    conn.send(("state", cart.plant.state.copy()))
                elif kind == "stop":
                    break
        except (EOFError, OSError):  # the controller is gone
            pass
        stop.set()

    conn.send(("ready", os.getpid()))
    listener = threading.Thread(target=listen, name="cart-pipe", daemon=True)
    listener.start()
    try:
        cart.run(stop)
    finally:
        bus.shutdown()
    try:
        conn.send(("report", CartReport.of(cart, faulty)))
    except (BrokenPipeError, OSError):  # nobody to tell
        pass
