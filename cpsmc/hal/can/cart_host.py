"""Where a run's own virtual cart runs (``hal=can`` with ``hal.virtual_cart=true``):
in a process of its own (the default), or as a thread of the controller's.

============================  =================================================
``hal.virtual_cart_process``  where the cart runs, and the bus between the two
============================  =================================================
true (default)                a child process forked from the controller's, on
                              a ``unix_datagram`` channel private to the run (a
                              fresh directory of mode 0700, removed when the
                              cart stops): the cart has an interpreter of its
                              own, so its physics never holds the controller's
                              GIL. Linux only (:func:`cart_process_supported`);
                              elsewhere the run says so and takes the thread
false                         a thread of the controller's process, on
                              python-can's ``virtual`` bus: one interpreter
                              lock for the loop, the cart and the log writer
============================  =================================================

The child is forked, not spawned: it is a copy of the built experiment (plant,
sensors, compiled kernels), with no import and no build, and its physics is the
one the thread would run. It uses nothing of the parent's but its own bus end
and its pipe: it writes no log and serves no live view, so a lock another
thread of the parent held at the fork is never needed. It holds copies of the
parent's open files until it ends. It ignores SIGINT and SIGTERM, which a
terminal, ``timeout`` or a CI's cancellation send to the whole process group:
the controller stops the run safely, then the cart. It stops when its pipe
closes, so a controller that is killed takes its cart (and the channel) with it.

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
import sys
import tempfile
import threading
from typing import Callable, Iterable, Optional

import numpy as np

from cpsmc.hal.can.virtual_cart import VirtualCart

#: How long a stopping cart may take to serve its last frames and report (s).
STOP_TIMEOUT_S = 5.0
#: How long the session waits for the true state (s): it is read just before the
#: safe stop, which a silent cart process must not hold up.
STATE_TIMEOUT_S = 0.1
#: How long the child may take to open its bus and say it is ready (s).
READY_TIMEOUT_S = 10.0


def cart_process_supported() -> bool:
    """Whether the run's cart can be a forked process here: Linux, where a
    fork copies the parent as it is (macOS forbids much in a forked child of a
    process with threads; Windows cannot fork)."""
    return sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()


def summed(counts: Iterable[dict]) -> dict:
    """Counters added up key by key."""
    out: dict = {}
    for c in counts:
        for key, value in c.items():
            out[key] = out.get(key, 0) + value
    return out


@dataclasses.dataclass
class CartReport:
    """What a virtual cart counted in a run (the metrics' ``cart`` object and
    the fault outcome's evidence). Times are the link clock's (s, the
    machine's monotonic clock, the same in both processes). A cart process
    that ended without reporting has ``reported`` false and None for what is
    unknown (:meth:`lost`)."""

    pid: int                            # the process the cart ran in
    reported: bool                      # the cart said this itself
    events: list                        # (time s, what) of each change of state, session, fault
    rejected: Optional[dict]            # frames it refused, by reason
    saturated: Optional[dict]           # readings it encoded at a signal's limit, by signal
    state: Optional[int]                # the motor driver's state at the end (cpsmc.hal.driver)
    overruns: Optional[int]             # times its physics fell more than 50 ms behind
    faults: list                        # the first exception of each CartFault stop
    crash: Optional[str]                # why it stopped outside its periods, if it did
    volts: Optional[list]               # the axle voltages at the end (V)
    link_stats: Optional[dict]          # what the cart's end of a link fault did, by kind
    bus_dropped: Optional[int]          # frames its bus could not deliver (a node's full queue)

    @classmethod
    def lost(cls, pid: int, why: str) -> "CartReport":
        """The report of a cart process that ended without one (killed, crashed, hung)."""
        return cls(pid, False, [], None, None, None, None, [], why, None, None, None)

    @classmethod
    def of(cls, cart: VirtualCart, faulty_buses=(), bus=None) -> "CartReport":
        return cls(os.getpid(), True, list(cart.events), dict(cart.link.protocol.rejected),
                   dict(cart.link.protocol.saturated), int(cart.state), int(cart.overruns),
                   list(cart.faults), getattr(cart, "crash", None), [float(v) for v in cart.volts],
                   summed(b.stats for b in faulty_buses), getattr(bus, "dropped", None))


#: What a host is made from: a function of the cart's bus end that returns the
#: cart and the buses of its end that inject a link fault.
MakeCart = Callable[[object], tuple[VirtualCart, list]]


class ThreadCart:
    """The cart as a daemon thread of this process (``hal.virtual_cart_process=false``),
    on ``bus``, which it shuts down when it stops."""

    def __init__(self, bus, make: MakeCart):
        self.bus = bus
        try:
            self.cart, self.faulty = make(bus)
        except BaseException:
            bus.shutdown()
            raise
        self.thread, self._stop = self.cart.start_thread()

    def arm(self, t0: float) -> None:
        for bus in self.faulty:
            bus.arm(t0)

    def plant_state(self) -> Optional[np.ndarray]:
        return self.cart.plant.state.copy()

    def stop(self) -> CartReport:
        self._stop.set()
        self.thread.join(timeout=STOP_TIMEOUT_S)
        self.bus.shutdown()  # (a cart stuck in a period: its daemon thread is left, its bus closed)
        if self.thread.is_alive():
            return CartReport.lost(os.getpid(), f"the cart's thread did not stop within {STOP_TIMEOUT_S:g} s")
        return CartReport.of(self.cart, self.faulty, self.bus)


class CartProcess:
    """The cart in a forked child process on a private ``unix_datagram``
    channel (the default). :attr:`channel` is the directory both ends open.
    A request the child does not answer in time breaks the pipe for good:
    later ones get None or a lost report, never an answer to another."""

    def __init__(self, open_bus: Callable[[str], object], make: MakeCart, ready_timeout_s: float = READY_TIMEOUT_S):
        self.channel = tempfile.mkdtemp(prefix="cpsmc-cart-")  # mode 0700: this user's alone
        ctx = multiprocessing.get_context("fork")
        self._conn, child_end = ctx.Pipe()
        self.process = ctx.Process(target=_serve, args=(child_end, self._conn, open_bus, make, self.channel),
                                   name="cpsmc-virtual-cart", daemon=True)
        try:
            self.process.start()
            child_end.close()
            try:
                self._reply("ready", ready_timeout_s)
            except (EOFError, OSError, TimeoutError) as exc:
                self.process.join(timeout=STOP_TIMEOUT_S)
                raise RuntimeError(f"the virtual cart's process did not start: {exc}") from None
        except BaseException:
            self._end()
            raise

    def arm(self, t0: float) -> None:
        try:
            self._conn.send(("arm", t0))
        except OSError:  # a cart process that is gone: the loop finds it silent
            pass

    def plant_state(self) -> Optional[np.ndarray]:
        """The true state now; None from a cart process that does not answer."""
        try:
            self._conn.send(("state", None))
            return self._reply("state", STATE_TIMEOUT_S)
        except (EOFError, OSError, TimeoutError):
            return None

    def stop(self) -> CartReport:
        """Stop serving and report (:meth:`CartReport.lost` from a process that cannot)."""
        try:
            self._conn.send(("stop", None))
            return self._reply("report", STOP_TIMEOUT_S)
        except (EOFError, OSError, TimeoutError) as exc:
            self._end()  # (joined first, so that its exit code is known)
            return CartReport.lost(self.process.pid, f"the cart's process gave no report ({exc}; "
                                                     f"exit code {self.process.exitcode})")
        finally:
            self._end()

    def _reply(self, expected: str, timeout: float):
        """The child's answer ``expected``; any other outcome breaks the pipe."""
        try:
            if not self._conn.poll(timeout):
                raise TimeoutError(f"no answer within {timeout:g} s")
            kind, value = self._conn.recv()
        except BaseException:
            self._conn.close()
            raise
        if kind == expected:
            return value
        self._conn.close()
        raise EOFError(value if kind == "error" else f"it said {kind!r}, not {expected!r}")

    def _end(self) -> None:
        """The child gone (it has reported, or it is stopped) and the channel removed."""
        if not self._conn.closed:
            self._conn.close()  # a child still serving sees its pipe close and stops
        if self.process.pid is not None:  # (started)
            self.process.join(timeout=STOP_TIMEOUT_S)
            if self.process.is_alive():
                self.process.kill()
                self.process.join()
        shutil.rmtree(self.channel, ignore_errors=True)


def _serve(conn, parent_end, open_bus: Callable[[str], object], make: MakeCart, channel: str) -> None:
    """The child: serve the bus until told to stop or the pipe closes, then
    report; the channel goes with it."""
    for sig in (signal.SIGINT, signal.SIGTERM):  # the group's: the controller stops the run, then the cart
        signal.signal(sig, signal.SIG_IGN)
    parent_end.close()  # (its copy from the fork): so the pipe closes when the controller goes
    try:
        try:
            bus = open_bus(channel)
            cart, faulty = make(bus)
        except Exception as exc:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
            return
        stop = threading.Event()

        def listen() -> None:
            """The pipe's requests, until "stop" or its end. Only this thread
            writes to the pipe until the cart stops; then only the main one."""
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
        listener.join()
        try:
            conn.send(("report", CartReport.of(cart, faulty, bus)))
        except OSError:  # nobody to tell
            pass
    finally:
        shutil.rmtree(channel, ignore_errors=True)
