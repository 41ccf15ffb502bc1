"""``hal=can``: one HIL run, against a virtual cart in this process (python-can
``virtual`` bus, the default) or a separate cart on any other bus.

Builds the controller-side HAL (:mod:`cpsmc.hal.can`), the estimator and the
drivetrain, starts the in-process :class:`cpsmc.virtual_cart.VirtualCart` if
asked, runs :class:`cpsmc.loop.RealTimeLoop`, and hands rows and frames to the
recorder. The metrics are those of the estimate (the controller's view; the
true state is the cart's).
"""

from __future__ import annotations

import sys
import threading
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from cpsmc import kernels
from cpsmc.drivetrain import DCMotor, Drivetrain
from cpsmc.hal.can import CanEncoder, CanImu, CanLink, CanMotor, open_bus
from cpsmc.hal.estimator import StateEstimator
from cpsmc.hal.protocol import DBC_PATH, CartProtocol
from cpsmc.hal.sensors import SensorSpec, SimSensors
from cpsmc.faults import FaultSpec, FaultyBus
from cpsmc.loop import RealTimeLoop
from cpsmc.virtual_cart import VirtualCart


NODE_FAULTS = ("sensor_silent", "sensor_stuck", "motor_dead")  # faults of the cart's nodes


def motor_model(cfg: dict) -> tuple[DCMotor, float]:
    """The cart's motors and wheel radius (m): the rigid-body plant's own, or
    the defaults on the analytic plant's virtual wheels."""
    pcfg = cfg["plant"]
    if pcfg["backend"] == "pymunk":
        return DCMotor(**pcfg["motor"]), float(pcfg["wheel_radius"])
    return DCMotor(), float(cfg["hal"]["sensor"]["wheel_radius"])


def dbc_path(cfg: dict) -> Path:
    return Path(cfg["hal"]["dbc"]) if cfg["hal"].get("dbc") else DBC_PATH


def make_virtual_cart(plant, bus, cfg: dict, rng: np.random.Generator, g: float,
                      fault: Optional[FaultSpec] = None) -> VirtualCart:
    hcfg = cfg["hal"]
    motor, radius = motor_model(cfg)
    spec = SensorSpec(**hcfg["sensor"])
    sensors = SimSensors(plant, spec, rng, g, realistic=hcfg["sensors"] == "realistic")
    link = CanLink(bus, CartProtocol(dbc_path(cfg)), record_frames=False)
    return VirtualCart(plant, link, sensors, motor, radius, track_limit_m=hcfg["track_limit_m"],
                       watchdog_s=hcfg["watchdog_s"], fault=fault)


def fault_outcome(fault: FaultSpec, result, loop, cart, faulty) -> dict:
    """What an injected fault led to: detected by whom, when, and how long
    from the fault to motors off (s, from the loop's start t0; every fault
    starts ``start_s`` after it)."""
    t0 = loop.t0
    detected_by, detected_at = None, None
    if result.reason is not None and result.reason != "controller died (injected)":
        detected_by, detected_at = "controller", loop.t_end - t0
    elif result.status_code != kernels.ST_RUNNING:
        detected_by, detected_at = "controller", loop.t_end - t0
    if cart is not None:
        for t, what in cart.events:
            if what.startswith(("watchdog", "emergency stop", "track limit")) and t - t0 >= fault.start_s:
                if detected_by is None:
                    detected_by, detected_at = "cart", t - t0
                break
    stats = {}
    for bus in faulty:
        for key, value in bus.stats.items():
            stats[key] = stats.get(key, 0) + value
    return {
        "kind": fault.kind, "severity": fault.severity, "injected_at_s": fault.start_s,
        "detected": detected_by is not None, "detected_by": detected_by,
        "time_to_safe_stop_s": None if detected_at is None else max(0.0, detected_at - fault.start_s),
        "link": stats,
        "rejected_by_controller": dict(loop.link.protocol.rejected),
        "rejected_by_cart": dict(cart.link.protocol.rejected) if cart is not None else None,
    }


def run_hil(exp, sink: Optional[Callable] = None, frame_log=None,
            stop: Optional[Callable[[], bool]] = None,
            writer_gate: Optional[threading.Event] = None) -> tuple[dict, dict, Optional[VirtualCart]]:
    """Run ``exp`` (built with hal=can) in wall-clock time; log rows go to
    ``sink``, every CAN frame to ``frame_log`` (a
    :class:`cpsmc.recorder.CanFrameLog`), encoded in each period's idle end;
    ``writer_gate`` (the recorder's) is closed while a period is sensing,
    computing and commanding.
    Returns (metrics, loop statistics, the in-process virtual cart or None)."""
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
            node_fault = fault if fault.kind in NODE_FAULTS else None
            cart = make_virtual_cart(exp.plant, cart_bus, cfg, cart_rng, exp.design_model.params.g,
                                     fault=node_fault)
            cart_thread, cart_stop = cart.start_thread()
        link = CanLink(bus, protocol, record_frames=frame_log is not None)
        motor_params, radius = motor_model(cfg)
        spec = SensorSpec(**hcfg["sensor"])
        estimator = StateEstimator(spec, exp.settings.Ts, exp.design_model.params.g)
        drivetrain = Drivetrain(motor_params, radius)
        def segment(rows: np.ndarray) -> None:
            if sink is not None:
                sink(rows)
            if frame_log is not None:
                frame_log.flush()

        def started(t0: float) -> None:
            for b in faulty:
                b.arm(t0)
            if cart is not None:
                cart.arm_fault(t0)
            if frame_log is not None:
                frame_log.t0 = t0

        def idle(deadline: float) -> None:
            frame_log.encode(link.frames, deadline, link.clock)

        previous = sys.getswitchinterval()
        # Hand the GIL over within 0.5 ms, not 5 ms. A busy-waiting loop never
        # blocks: the log writer's thread gets the GIL only when forced, so
        # each such handover is kept to 50 us.
        sys.setswitchinterval(5e-5 if hcfg["busy_wait"] else 5e-4)
        try:
            loop = RealTimeLoop(link, CanMotor(link, motor_params.V_max), CanEncoder(link), CanImu(link),
                                estimator, exp.controller, drivetrain, exp.settings.Ts,
                                exp.settings.duration_s, theta_limit=exp.settings.theta_limit,
                                settle_band=exp.settings.settle_band,
                                sensor_timeout_periods=hcfg["sensor_timeout_periods"],
                                sync_wait=hcfg["sync_wait"], stop=stop, sink=segment,
                                on_start=started, idle=idle if frame_log is not None else None,
                                die_at_s=fault.start_s if fault.kind == "controller_dead" else None,
                                busy_wait=hcfg["busy_wait"], connect_timeout_s=hcfg["connect_timeout_s"],
                                # hand-overs every segment_s / 2: a crash loses at most segment_s
                                segment_periods=max(1, int(round(exp.settings.segment_s / (2 * exp.settings.Ts)))),
                                gate=writer_gate)
            result = loop.run()
            if fault.kind == "controller_dead" and cart is not None:
                # Give the cart's watchdog the time it needs to act, then look.
                deadline = loop.t_end + 4 * hcfg["watchdog_s"]
                while loop.clock.now() < deadline and cart.state == 1:
                    loop.clock.sleep_until(min(deadline, loop.clock.now() + 0.005))
            true_end = cart.plant.state if cart is not None else None  # before it falls, unpowered
        finally:
            sys.setswitchinterval(previous)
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
    metrics = result.metrics.summary(result.status_code, exp.u_ref, result.reason)
    if fault.kind != "none":
        metrics["fault"] = fault_outcome(fault, result, loop, cart, faulty)
    metrics["metrics_source"] = "estimate (the controller's view over CAN)"
    metrics["loop"] = result.loop
    if cart is not None:
        metrics["cart"] = {"rejected_frames": dict(cart.link.protocol.rejected),
                           "state": int(cart.state), "events": [e[1] for e in cart.events],
                           "physics_overruns": cart.overruns,
                           "true_state_end": [float(v) for v in true_end]}
    return metrics, result.loop, cart
