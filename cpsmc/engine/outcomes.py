"""What an injected fault led to (``metrics.json``'s ``fault`` object): detected by
whom, when, and how long from the fault to motors off."""

from __future__ import annotations

from cpsmc.engine.control_loop import DIED
from cpsmc.hal.faults import FaultSpec
from cpsmc.numerics import kernels


def fault_outcome(fault: FaultSpec, result, cart_events=(), link_stats=None, **extra) -> dict:
    """What an injected fault led to: detected by whom, when, and how long
    from the fault to motors off (s, from the loop's start ``result.t0``;
    every fault starts ``start_s`` after it). ``cart_events``: (clock time,
    what) of the cart's own stops."""
    t0 = result.t0
    detected_by, detected_at = None, None
    if (result.reason is not None and result.reason != DIED) or result.status_code != kernels.ST_RUNNING:
        detected_by, detected_at = "controller", result.t_end - t0
    for t, what in cart_events:
        if what.startswith(("watchdog", "emergency stop", "track limit")) and t - t0 >= fault.start_s - 1e-9:
            if detected_by is None:
                detected_by, detected_at = "cart", t - t0
            break
    return {
        "kind": fault.kind, "severity": fault.severity, "injected_at_s": fault.start_s,
        "detected": detected_by is not None, "detected_by": detected_by,
        "time_to_safe_stop_s": None if detected_at is None else max(0.0, detected_at - fault.start_s),
        "link": dict(link_stats or {}), **extra,
    }


def sim_fault_outcome(fault: FaultSpec, result, cart) -> dict:
    """:func:`fault_outcome` of a hal=sim run."""
    return fault_outcome(fault, result, getattr(cart, "events", ()), getattr(cart, "stats", {}),
                         rejected_by_controller={}, rejected_by_cart=None, hal="sim")
