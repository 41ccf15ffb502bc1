"""The session runner: one run of the one control loop on a wall-clock cart.

Every cart that is not advanced in lock-step with a plant of this process
(``hal=can``, a plug-in's backend; :attr:`cpsmc.hal.interface.CartInterface.lockstep`)
runs here, in this order:

1. the cart class from the cart registry (:data:`cpsmc.hal.CARTS`), opened for
   the run by its :meth:`~cpsmc.hal.interface.CartInterface.session`;
2. a node fault as a wrapper (:class:`cpsmc.hal.faults.FaultyCart`);
3. the estimator, unless the cart's frames carry the whole state;
4. the real-time settings (``hal.realtime``) and the GIL's switch interval;
5. :class:`cpsmc.engine.control_loop.ControlLoop` on the cart's clock;
6. the metrics, once: the estimate's (the controller's view; the true state
   is the cart's), the ``loop`` object, the chattering, the fault outcome and
   the backend's own keys.

No backend is named here: what differs between carts is in their classes.
"""

from __future__ import annotations

import dataclasses
import sys
import threading
from typing import Callable, Optional

import numpy as np

from cpsmc.core.metrics import log_chattering
from cpsmc.engine.closed_loop import loop_settings
from cpsmc.engine.control_loop import ControlLoop, LoopHooks, LoopResult
from cpsmc.engine.outcomes import fault_outcome
from cpsmc.hal import CARTS
from cpsmc.hal.estimator import StateEstimator
from cpsmc.hal.faults import NODE_FAULTS, FaultyCart
from cpsmc.hal.interface import CartInterface
from cpsmc.hal.realtime import realtime


@dataclasses.dataclass
class SessionResult:
    """What a session gives back: metrics.json's numbers, the loop's own
    result (its log rows, timing) and the backend that was driven."""

    metrics: dict
    loop: LoopResult
    backend: CartInterface


def run_session(exp, sink: Optional[Callable[[np.ndarray], None]] = None,
                stop: Optional[Callable[[], bool]] = None,
                on_skip: Optional[Callable[[float, int], None]] = None,
                frame_log=None, writer_gate: Optional[threading.Event] = None) -> SessionResult:
    """Run ``exp`` on its cart in wall-clock time (the steps of the module doc).
    Log rows go to ``sink``; ``frame_log`` (a :class:`cpsmc.io.recorder.CanFrameLog`)
    gets the frames of a cart that logs them; ``writer_gate`` (the recorder's)
    is closed while a period is sensing, computing and commanding; ``stop()``
    ends the run early; ``on_skip(t, periods)`` hears of periods the loop woke
    too late to run."""
    hal = exp.config.hal
    cls = CARTS.get(hal.name)
    fault = exp.fault
    with cls.session(exp, frame_log=frame_log, stop=stop) as backend:
        cart = FaultyCart(backend, fault, delay_commands=False) if fault.kind in NODE_FAULTS else backend
        estimator = None
        if not cls.full_state:
            estimator = StateEstimator(exp.sensor_spec, exp.settings.Ts, exp.design_model.params.g)

        def segment(rows: np.ndarray) -> None:
            if sink is not None:
                sink(rows)
            backend.segment_written()

        hooks = LoopHooks(stop=stop, sink=segment, gate=writer_gate, idle=backend.idle_work, on_skip=on_skip)
        result, applied = run_wall_clock(exp, cart, estimator, backend.loop_clock(), hooks,
                                         busy_wait=backend.busy_wait)
        backend.finish()
    metrics = result.metrics.summary(result.status_code, exp.u_ref, result.reason)
    metrics["loop"] = {**result.loop, **backend.report, "realtime": applied}
    metrics.update(log_chattering(result.log, metrics["status"]))
    if fault.kind != "none":
        events, link_stats, extra = backend.fault_evidence()
        metrics["fault"] = fault_outcome(fault, result, events, link_stats, **extra, hal=hal.name)
    metrics.update(backend.session_metrics())
    return SessionResult(metrics, result, backend)


def run_wall_clock(exp, cart, estimator, clock, hooks: LoopHooks, busy_wait: bool = False):
    """The one loop on ``cart`` in wall-clock time, with ``hal.realtime``
    applied; returns (LoopResult, the real-time options applied)."""
    hal = exp.config.hal
    settings = loop_settings(exp.settings, sensor_timeout_periods=hal.sensor_timeout_periods,
                             start_delay_s=0.01)
    loop = ControlLoop(cart, exp.controller, settings, clock, estimator=estimator, hooks=hooks)
    previous = sys.getswitchinterval()
    # Hand the GIL over within 0.5 ms, not 5 ms. A busy-waiting loop never
    # blocks: the log writer's thread gets the GIL only when forced, so
    # each such handover is kept to 50 us.
    sys.setswitchinterval(5e-5 if busy_wait else 5e-4)
    try:
        with realtime(hal.realtime) as applied:
            return loop.run(), applied
    finally:
        sys.setswitchinterval(previous)
