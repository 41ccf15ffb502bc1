"""``hal=can`` as a cart backend: the :class:`cpsmc.hal.can.cart.CanCart` of one
run and what its session opens and closes.

:meth:`CanBackend.session` opens the bus (wrapped in a link fault if one is
asked for) and, when ``hal.virtual_cart`` is true, the run's own
:class:`cpsmc.hal.can.virtual_cart.VirtualCart`: in a process of its own on a
private channel, or as a thread of this one (:mod:`cpsmc.hal.can.cart_host`),
and yields the backend; at the end it stops the cart and shuts the buses
down. During the run the backend arms the link faults with the loop's clock,
hands every frame to the recorder's frame log in each period's idle end, and
afterwards says what the fault outcome and ``metrics.json`` need (the link's
counts, the virtual cart's own). The session runner
(:func:`cpsmc.engine.session.run_session`) drives it as it drives any backend.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
from pathlib import Path
from typing import Optional

import can
import numpy as np
from can import CanInitializationError

from cpsmc.common.checks import positive_setting as _positive
from cpsmc.common.checks import require as _require
from cpsmc.common.errors import ConfigError
from cpsmc.core.drivetrain import DCMotor, Drivetrain
from cpsmc.hal import realtime
from cpsmc.hal.base import Clock
from cpsmc.hal.can.cart import CanCart, CanLink, only_loopback, open_bus
from cpsmc.hal.can.cart_host import (READY_TIMEOUT_S, CartProcess, CartReport, ThreadCart, cart_process_supported,
                                     summed)
from cpsmc.hal.can.protocol import DBC_PATH, CartProtocol
from cpsmc.hal.can.unixbus import channel_dir
from cpsmc.hal.can.virtual_cart import VirtualCart
from cpsmc.hal.faults import FaultyBus
from cpsmc.hal.sensors import SimSensors

#: Below this control period (s) a cart in the controller's thread, sharing Python's GIL
#: with it, answers late (benchmarks/bench_hil.py compares it with the cart's own process).
THREAD_CART_MIN_TS = 0.005


def motor_model(config) -> tuple[DCMotor, float]:
    """The cart's motors and wheel radius (m): the rigid-body plant's own, or
    the defaults on the analytic plant's virtual wheels (``config``: the run's
    typed config)."""
    plant = config.plant
    if plant.backend == "pymunk":
        return DCMotor(**dataclasses.asdict(plant.motor)), float(plant.wheel_radius)
    return DCMotor(), float(config.hal.sensor.wheel_radius)


def run_dbc(hal) -> Path:
    """The CAN database both nodes speak: ``hal.dbc``, else cart.dbc (``hal``: the typed ``config.hal``)."""
    return Path(hal.dbc) if hal.dbc else DBC_PATH


def make_virtual_cart(exp, bus, rng: np.random.Generator) -> VirtualCart:
    """The virtual cart of a built experiment, around its plant, on ``bus``
    (its sensors' noise from ``rng``)."""
    hal, plant = exp.config.hal, exp.plant
    motor, radius = motor_model(exp.config)
    sensors = SimSensors(plant, exp.sensor_spec, rng, exp.design_model.params.g,
                         realistic=hal.sensors == "realistic")
    link = CanLink(bus, CartProtocol(run_dbc(hal)), record_frames=False)
    return VirtualCart(plant, link, sensors, motor, radius, track_limit_m=hal.track_limit_m,
                       watchdog_s=hal.watchdog_s)


def cart_process(hal) -> bool:
    """Whether the run's own cart runs in a process of its own (asked, and possible here)."""
    return bool(hal.virtual_cart and hal.virtual_cart_process and cart_process_supported())


def can_interfaces() -> frozenset:
    """python-can's interfaces, its own and those of its ``can.interface`` entry points."""
    return frozenset(can.interfaces.VALID_INTERFACES)


def _check_can(config, Ts: float) -> None:
    """hal=can runs in wall-clock time: the limits of a real loop, the bus, the
    DBC and the real-time options (one-line ConfigErrors naming the key;
    ``config``: the run's typed config)."""
    hal = config.hal
    _require("controller.Ts", Ts >= 1e-3, ">= 0.001 s for a wall-clock loop", Ts)
    _require("plant.model", config.plant.model == "upright", "upright (a cart's pendulum stands up)",
             config.plant.model)
    for key in ("watchdog_s", "track_limit_m", "sensor_timeout_periods", "sync_wait", "connect_timeout_s"):
        _positive(f"hal.{key}", getattr(hal, key))
    _require("hal.sync_wait", hal.sync_wait < 1, "< 1 (a fraction of the period)", hal.sync_wait)
    interface = hal.can.interface
    interfaces = can_interfaces()
    _require("hal.can.interface", isinstance(interface, str) and interface in interfaces,
             f"one of {sorted(interfaces)}", interface)
    _require("hal.can.interface", interface != "udp_multicast" or only_loopback(),
             "an interface that stays on this machine (udp_multicast sends off the machine; "
             "use it only inside a private network namespace, unshare -rn)", interface)
    if interface == "unix_datagram":
        try:
            channel_dir(str(hal.can.channel), create=False)
        except CanInitializationError as exc:
            raise ConfigError(f"hal.can.channel: {str(exc).removeprefix('unix_datagram: ')}") from None
    _require("hal.virtual_cart", not hal.virtual_cart or interface == "virtual",
             "false unless hal.can.interface=virtual (a separate cart serves other buses)",
             hal.virtual_cart)
    if hal.virtual_cart and hal.busy_wait:
        _require("hal.busy_wait", cart_process(hal),
                 "false with the cart in the controller's thread (a spinning loop holds Python's GIL "
                 "and starves the cart's thread; hal.virtual_cart_process=true runs it apart)", True)
        _require("hal.busy_wait", len(os.sched_getaffinity(0)) > 1,
                 "false on one CPU (a spinning loop starves the run's cart process)", True)
    if hal.dbc is not None:
        check_dbc(hal.dbc)
    realtime.check(hal.realtime)


def check_dbc(path) -> None:
    """hal.dbc: a CAN database that cantools reads and that has every message
    of cart.dbc with the same signals (the protocol both nodes speak)."""
    _require("hal.dbc", Path(path).is_file(), "an existing .dbc file", path)
    try:
        theirs = CartProtocol(path).db
    except Exception as exc:  # cantools raises many kinds for a file that is no DBC
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ConfigError(f"hal.dbc: {path} is not a CAN database cantools can read ({first[:120]})") from None
    ours = CartProtocol(DBC_PATH).db
    for message in ours.messages:
        try:
            found = theirs.get_message_by_name(message.name)
        except KeyError:
            raise ConfigError(f"hal.dbc: {path} has no message {message.name} (the cart protocol needs it)") from None
        missing = {sig.name for sig in message.signals} - {sig.name for sig in found.signals}
        if missing:
            raise ConfigError(f"hal.dbc: {path}: message {message.name} lacks signals {sorted(missing)}")


class CanBackend(CanCart):
    """The CAN cart of one run (``hal=can``), made by :meth:`session`."""

    name = "can"
    logs_frames = True
    link_faults = True

    #: Set by :meth:`session`: the host of the run's own virtual cart (or None), the
    #: buses of this end that inject a link fault, the recorder's frame log (or None).
    cart_host = None
    faulty_buses: tuple = ()
    frame_log = None
    raw_bus = None  # this end's bus, under a link fault's wrapper
    #: After the session: what the run's own virtual cart counted (or None).
    cart_report: Optional[CartReport] = None
    true_state_end = None

    check_config = staticmethod(_check_can)

    @classmethod
    def attachments(cls, config) -> dict[str, bytes]:
        """Files the run's log carries: the CAN database."""
        return {"cart.dbc": run_dbc(config.hal).read_bytes()}

    @classmethod
    @contextlib.contextmanager
    def session(cls, exp, frame_log=None, stop=None):
        hal, seed = exp.config.hal, exp.config.seed
        bus_cfg = hal.can
        apart = cart_process(hal)
        in_thread = hal.virtual_cart and not apart
        if in_thread and hal.virtual_cart_process:
            print("note: the run's cart runs as a thread of this process here (a cart process is forked, "
                  "on Linux only)", file=sys.stderr)
        if in_thread and exp.settings.Ts < THREAD_CART_MIN_TS:
            print(f"note: at controller.Ts={exp.settings.Ts:g} s the cart in the controller's thread shares "
                  "Python's GIL with it and answers late; hal.virtual_cart_process=true runs it apart",
                  file=sys.stderr)
        fault = exp.fault
        fault_rng = np.random.default_rng([seed, 2])

        def make_cart(cart_bus, rng):
            """The run's virtual cart on ``cart_bus`` (its end of a link fault from ``rng``)."""
            faulty = []
            if fault.active_on_link:
                cart_bus = FaultyBus(cart_bus, fault, rng)
                faulty.append(cart_bus)
            # The cart's noise has its own stream of the run's seed.
            return make_virtual_cart(exp, cart_bus, np.random.default_rng([seed, 1])), faulty

        host = bus = None
        try:
            if apart:
                # Forked before this end's bus exists, so the child holds no socket of it. Its end
                # of a link fault draws its own stream: a copy of this end's would drop the same frames.
                # Its start-up (building the simulated cart) is the simulator's, not the cart's
                # answer on the bus, so a short hal.connect_timeout_s never cuts it short.
                host = CartProcess(lambda channel: open_bus("unix_datagram", channel),
                                   lambda cart_bus: make_cart(cart_bus, np.random.default_rng([seed, 3])),
                                   ready_timeout_s=max(READY_TIMEOUT_S, hal.connect_timeout_s))
                bus = open_bus("unix_datagram", host.channel)
            else:
                bus = open_bus(bus_cfg.interface, bus_cfg.channel, bus_cfg.bitrate)
                if in_thread:
                    host = ThreadCart(open_bus(bus_cfg.interface, bus_cfg.channel),
                                      lambda cart_bus: make_cart(cart_bus, fault_rng))
            raw_bus, faulty = bus, []
            if fault.active_on_link:
                bus = FaultyBus(bus, fault, fault_rng)
                faulty.append(bus)
            link = CanLink(bus, CartProtocol(run_dbc(hal)), record_frames=frame_log is not None)
            motor_params, radius = motor_model(exp.config)
            backend = cls(link, motor_params.V_max, Drivetrain(motor_params, radius), exp.settings.Ts,
                          sync_wait=hal.sync_wait, connect_timeout_s=hal.connect_timeout_s,
                          reset_physics=hal.session_reset, stop=stop, busy_wait=hal.busy_wait,
                          watchdog_s=hal.watchdog_s)
            backend.cart_host, backend.raw_bus, backend.faulty_buses = host, raw_bus, tuple(faulty)
            backend.frame_log = frame_log
            yield backend
            if host is not None:
                backend.cart_report = host.stop()
                host = None
        finally:
            if host is not None:  # (an exception above: the cart goes all the same)
                host.stop()
            if bus is not None:
                bus.shutdown()

    # --- the session runner's hooks (cpsmc.hal.interface.CartInterface) -------------------
    def loop_clock(self) -> Clock:
        return Clock(spin_s=math.inf) if self.busy_wait else Clock()

    def arm(self, t0: float) -> None:
        super().arm(t0)
        for bus in self.faulty_buses:
            bus.arm(t0)
        if self.cart_host is not None:
            self.cart_host.arm(t0)
        if self.frame_log is not None:
            self.frame_log.t0 = t0

    def segment_written(self) -> None:
        if self.frame_log is not None:
            self.frame_log.flush()

    @property
    def idle_work(self):
        if self.frame_log is None:
            return None
        return lambda deadline: self.frame_log.encode(self.link.frames, deadline, self.link.clock)

    def deactivate(self, t: float) -> None:
        # The true pendulum as the run left it, read before the motors go off and the
        # session closes: a virtual cart runs on in real time, and unpowered it falls.
        if self.cart_host is not None:
            self.true_state_end = self.cart_host.plant_state()
        super().deactivate(t)

    def finish(self) -> None:
        if self.cart_host is not None and self.true_state_end is None:  # (a loop that never activated)
            self.true_state_end = self.cart_host.plant_state()
        if self.frame_log is not None:  # the rest, with no deadline now
            self.frame_log.encode(self.link.frames)
            self.frame_log.flush()

    def fault_evidence(self) -> tuple:
        cart = self.cart_report
        link_stats = summed([bus.stats for bus in self.faulty_buses]
                            + [cart.link_stats or {} if cart is not None else {}])
        return (cart.events if cart is not None else (), link_stats,
                {"rejected_by_controller": dict(self.link.protocol.rejected),
                 "rejected_by_cart": cart.rejected if cart is not None else None})

    def session_metrics(self) -> dict:
        out = {"metrics_source": "estimate (the controller's view over CAN)"}
        heard = self.link.latest.get("HeartbeatCart")
        if heard is not None:  # what the cart said of itself last, any cart (its SaturatedSamples: cart.dbc)
            out["cart_reported"] = {"state": int(heard[0]["State"]),
                                    "saturated_samples": int(heard[0]["SaturatedSamples"]),
                                    "uptime_ms": int(heard[0]["UptimeMs"])}
        dropped = getattr(self.raw_bus, "dropped", None)
        if dropped is not None:  # a unix_datagram bus: frames a node's full queue did not take
            out["bus_dropped"] = {"controller": dropped}
        cart = self.cart_report
        if cart is not None:
            out["cart"] = {"rejected_frames": cart.rejected, "saturated_samples": cart.saturated,
                           "state": cart.state, "events": [e[1] for e in cart.events],
                           "physics_overruns": cart.overruns,
                           "true_state_end": None if self.true_state_end is None
                           else [float(v) for v in self.true_state_end]}
            if cart.crash is not None:
                out["cart"]["crash"] = cart.crash
            if cart.bus_dropped is not None:
                out.setdefault("bus_dropped", {})["cart"] = cart.bus_dropped
        return out
