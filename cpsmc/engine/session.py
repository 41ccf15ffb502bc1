"""``hal=can``: one HIL run, against a virtual cart in this process (python-can
``virtual`` bus, the default) or a separate cart on any other bus.

Builds the CAN backend (:class:`cpsmc.hal.can.cart.CanCart`, wrapped in a node
fault if one is asked for), the estimator and the drivetrain, starts the
in-process :class:`cpsmc.hal.can.virtual_cart.VirtualCart` if asked, runs the one
control loop (:class:`cpsmc.engine.control_loop.ControlLoop`) on the wall clock,
and hands rows and frames to the recorder. The metrics are those of the estimate (the controller's view; the
true state is the cart's).
"""

from __future__ import annotations

import math
import sys
import threading
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from cpsmc.core.drivetrain import DCMotor, Drivetrain
from cpsmc.core.metrics import log_chattering
from cpsmc.engine.closed_loop import loop_settings
from cpsmc.engine.control_loop import ControlLoop, LoopHooks
from cpsmc.engine.outcomes import fault_outcome
from cpsmc.hal.base import Clock
from cpsmc.hal.can.cart import CanCart, CanLink, open_bus
from cpsmc.hal.can.protocol import DBC_PATH, CartProtocol
from cpsmc.hal.can.virtual_cart import VirtualCart
from cpsmc.hal.estimator import StateEstimator
from cpsmc.hal.faults import NODE_FAULTS, FaultSpec, FaultyBus, FaultyCart
from cpsmc.hal.realtime import realtime
from cpsmc.hal.sensors import SensorSpec, SimSensors


def motor_model(cfg: dict) -> tuple[DCMotor, float]:
    """The cart's motors and wheel radius (m): the rigid-body plant's own, or
    the defaults on the analytic plant's virtual wheels."""
    pcfg = cfg["plant"]
    if pcfg["backend"] == "pymunk":
        return DCMotor(**pcfg["motor"]), float(pcfg["wheel_radius"])
    return DCMotor(), float(cfg["hal"]["sensor"]["wheel_radius"])


def dbc_path(cfg: dict) -> Path:
    return Path(cfg["hal"]["dbc"]) if cfg["hal"].get("dbc") else DBC_PATH


def make_virtual_cart(plant, bus, cfg: dict, rng: np.random.Generator, g: float) -> VirtualCart:
    hcfg = cfg["hal"]
    motor, radius = motor_model(cfg)
    spec = SensorSpec(**hcfg["sensor"])
    sensors = SimSensors(plant, spec, rng, g, realistic=hcfg["sensors"] == "realistic")
    link = CanLink(bus, CartProtocol(dbc_path(cfg)), record_frames=False)
    return VirtualCart(plant, link, sensors, motor, radius, track_limit_m=hcfg["track_limit_m"],
                       watchdog_s=hcfg["watchdog_s"])


def run_hil(exp, sink: Optional[Callable] = None, frame_log=None,
            stop: Optional[Callable[[], bool]] = None,
            writer_gate: Optional[threading.Event] = None,
            on_skip: Optional[Callable[[float, int], None]] = None) -> tuple[dict, dict, Optional[VirtualCart]]:
    """Run ``exp`` (built with hal=can) in wall-clock time; log rows go to
    ``sink``, every CAN frame to ``frame_log`` (a
    :class:`cpsmc.io.recorder.CanFrameLog`), encoded in each period's idle end;
    ``writer_gate`` (the recorder's) is closed while a period is sensing,
    computing and commanding; ``on_skip(t, periods)`` hears of periods the
    loop woke too late to run (:class:`cpsmc.engine.control_loop.LoopHooks`).
    Returns (metrics, loop statistics, the in-process virtual cart or None)."""
    metrics, stats, cart, _ = can_session(exp, sink, frame_log, stop, writer_gate, on_skip)
    return metrics, stats, cart


def can_session(exp, sink: Optional[Callable] = None, frame_log=None,
                stop: Optional[Callable[[], bool]] = None,
                writer_gate: Optional[threading.Event] = None,
                on_skip: Optional[Callable[[float, int], None]] = None):
    """:func:`run_hil`, also returning the loop's own result (its log rows):
    (metrics, loop statistics, the in-process virtual cart or None, LoopResult)."""
    cfg = exp.cfg
    hcfg = cfg["hal"]
    bus_cfg = hcfg["can"]
    protocol = CartProtocol(dbc_path(cfg))
    fault = FaultSpec(**hcfg["fault"])
    fault_rng = np.random.default_rng([cfg["seed"], 2])
    bus = open_bus(bus_cfg["interface"], bus_cfg["channel"], bus_cfg["bitrate"])
    faulty = []
    if fault.active_on_link:
        bus = FaultyBus(bus, fault, fault_rng)
        faulty.append(bus)
    cart = cart_thread = cart_stop = None
    cart_bus = None
    try:
        if hcfg["virtual_cart"]:
            cart_bus = open_bus(bus_cfg["interface"], bus_cfg["channel"])
            if fault.active_on_link:
                cart_bus = FaultyBus(cart_bus, fault, fault_rng)
                faulty.append(cart_bus)
            # The cart's noise has its own stream of the run's seed.
            cart_rng = np.random.default_rng([cfg["seed"], 1])
            cart = make_virtual_cart(exp.plant, cart_bus, cfg, cart_rng, exp.design_model.params.g)
            cart_thread, cart_stop = cart.start_thread()
        link = CanLink(bus, protocol, record_frames=frame_log is not None)
        motor_params, radius = motor_model(cfg)
        spec = SensorSpec(**hcfg["sensor"])
        Ts = exp.settings.Ts
        estimator = StateEstimator(spec, Ts, exp.design_model.params.g)
        backend = CanCart(link, motor_params.V_max, Drivetrain(motor_params, radius), Ts,
                          sync_wait=hcfg["sync_wait"], connect_timeout_s=hcfg["connect_timeout_s"],
                          reset_physics=hcfg["session_reset"], stop=stop, busy_wait=hcfg["busy_wait"],
                          watchdog_s=hcfg["watchdog_s"])
        wrapped = FaultyCart(backend, fault, delay_commands=False) if fault.kind in NODE_FAULTS else backend

        def segment(rows: np.ndarray) -> None:
            if sink is not None:
                sink(rows)
            if frame_log is not None:
                frame_log.flush()

        def started(t0: float) -> None:
            for b in faulty:
                b.arm(t0)
            if frame_log is not None:
                frame_log.t0 = t0

        def idle(deadline: float) -> None:
            frame_log.encode(link.frames, deadline, link.clock)

        clock = Clock(spin_s=math.inf) if hcfg["busy_wait"] else Clock()
        hooks = LoopHooks(stop=stop, sink=segment, on_start=started, gate=writer_gate,
                          idle=idle if frame_log is not None else None, on_skip=on_skip)
        result, applied = run_wall_clock(exp, wrapped, estimator, clock, hooks, busy_wait=hcfg["busy_wait"])
        true_end = cart.plant.state if cart is not None else None  # before it falls, unpowered
        if frame_log is not None:  # the rest, with no deadline now
            frame_log.encode(link.frames)
            frame_log.flush()
    finally:
        if cart_stop is not None:
            cart_stop.set()
            cart_thread.join(timeout=2.0)
        bus.shutdown()
        if cart_bus is not None:
            cart_bus.shutdown()
    metrics, stats = loop_metrics(exp, result, backend, applied)
    metrics.update(log_chattering(result.log, metrics["status"]))
    if fault.kind != "none":
        link_stats = {}
        for b in faulty:
            for key, value in b.stats.items():
                link_stats[key] = link_stats.get(key, 0) + value
        metrics["fault"] = fault_outcome(
            fault, result, cart.events if cart is not None else (), link_stats,
            rejected_by_controller=dict(link.protocol.rejected),
            rejected_by_cart=dict(cart.link.protocol.rejected) if cart is not None else None, hal="can")
    metrics["metrics_source"] = "estimate (the controller's view over CAN)"
    if cart is not None:
        metrics["cart"] = {"rejected_frames": dict(cart.link.protocol.rejected),
                           "saturated_samples": dict(cart.link.protocol.saturated),
                           "state": int(cart.state), "events": [e[1] for e in cart.events],
                           "physics_overruns": cart.overruns,
                           "true_state_end": [float(v) for v in true_end]}
    return metrics, stats, cart, result


def run_wall_clock(exp, cart, estimator, clock, hooks: LoopHooks, busy_wait: bool = False):
    """The one loop on ``cart`` in wall-clock time, with ``hal.realtime``
    applied; returns (LoopResult, the real-time options applied)."""
    hcfg = exp.cfg["hal"]
    settings = loop_settings(exp.settings, sensor_timeout_periods=hcfg["sensor_timeout_periods"],
                             start_delay_s=0.01)
    loop = ControlLoop(cart, exp.controller, settings, clock, estimator=estimator, hooks=hooks)
    previous = sys.getswitchinterval()
    # Hand the GIL over within 0.5 ms, not 5 ms. A busy-waiting loop never
    # blocks: the log writer's thread gets the GIL only when forced, so
    # each such handover is kept to 50 us.
    sys.setswitchinterval(5e-5 if busy_wait else 5e-4)
    try:
        with realtime(hcfg["realtime"]) as applied:
            return loop.run(), applied
    finally:
        sys.setswitchinterval(previous)


def loop_metrics(exp, result, backend, applied) -> tuple[dict, dict]:
    """metrics.json of a wall-clock run on a cart: the estimate's metrics and
    the ``loop`` object (timing, the backend's counts, real-time options)."""
    metrics = result.metrics.summary(result.status_code, exp.u_ref, result.reason)
    stats = {**result.loop, **backend.report, "realtime": applied}
    metrics["loop"] = stats
    return metrics, stats


def run_cart(exp, sink: Optional[Callable] = None, stop: Optional[Callable[[], bool]] = None,
             writer_gate: Optional[threading.Event] = None,
             on_skip: Optional[Callable[[float, int], None]] = None) -> tuple[dict, object]:
    """A run on a third-party cart backend (``hal=<name>``, :mod:`cpsmc.hal`):
    its ``from_config``, the estimator unless its frames carry the state, a
    node fault as a wrapper, the wall clock. Returns (metrics, LoopResult)."""
    from cpsmc.hal import CARTS

    hcfg = exp.cfg["hal"]
    cls = CARTS.get(hcfg["name"])
    backend = cls.from_config(hcfg, exp)
    fault = FaultSpec(**hcfg["fault"])
    cart = FaultyCart(backend, fault, delay_commands=False) if fault.kind in NODE_FAULTS else backend
    estimator = None
    if not getattr(cls, "full_state", False):
        estimator = StateEstimator(SensorSpec(**hcfg["sensor"]), exp.settings.Ts, exp.design_model.params.g)
    hooks = LoopHooks(stop=stop, sink=sink, gate=writer_gate, on_skip=on_skip)
    result, applied = run_wall_clock(exp, cart, estimator, Clock(), hooks)
    metrics, _ = loop_metrics(exp, result, backend, applied)
    if fault.kind != "none":
        metrics["fault"] = fault_outcome(fault, result, getattr(backend, "events", ()), hal=hcfg["name"])
    metrics["metrics_source"] = f"estimate (the controller's view of {hcfg['name']})"
    return metrics, result
