"""The closed loop in simulated time: sense → control → actuate → advance.

Two engines run the same calls in the same order:

``loop``
    the one control loop (:class:`cpsmc.engine.control_loop.ControlLoop`) on a
    simulated cart (:class:`cpsmc.hal.sim.SimCart`): any plant, controller,
    sensors, faults and clock; the same loop that drives a cart over CAN.
``fused``
    the law's ``closed_loop_segment`` (:mod:`cpsmc.numerics.lawkernels`), the whole
    loop compiled, for the analytic plant with full state feedback and a
    numba-compiled law. Bit-identical to ``loop`` (tested), about two orders
    of magnitude faster.

``auto`` picks ``fused`` when it applies. The run is cut into segments of
``segment_s`` simulated seconds; after each, the log rows go to ``sink`` (the
recorder writes and flushes them), so a crash loses at most one segment.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Optional

import numpy as np

from cpsmc.common.checks import require_positive
from cpsmc.controllers.base import Controller
from cpsmc.core.metrics import MetricsAccumulator
from cpsmc.numerics import kernels
from cpsmc.plants.base import Plant
from cpsmc.plants.ode import AnalyticPlant

LogSink = Callable[[np.ndarray], None]


#: Integration steps in one run at most: hours of compute, not a typo's 1e300.
MAX_STEPS = 1e10


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """Timing and limits of one run.

    duration_s: run length (s); dt: integration step (s); Ts: control period
    (s, a whole multiple of dt; Ts = dt is a continuous, Simulink-like
    controller); log_dt: logging period (s, rounded up to a whole number of
    control periods; None logs every control period); theta_limit: |θ| that
    counts as fallen (rad); y_limit: track half-length (m); settle_band: |θ|
    band of the settling time (rad); segment_s: simulated time between log
    flushes (s).
    """

    duration_s: float = 10.0
    dt: float = 1e-4
    Ts: float = 1e-4
    log_dt: Optional[float] = 1e-3
    theta_limit: float = math.pi / 2
    y_limit: float = math.inf
    settle_band: float = 0.005
    segment_s: float = 1.0  # the most a crash may lose of the log, s (see segment_steps)

    def __post_init__(self):
        require_positive(self, ("duration_s", "dt", "Ts", "settle_band", "segment_s"))  # whole steps of each
        if self.duration_s / self.dt > MAX_STEPS:
            raise ValueError(f"duration_s: must be at most {MAX_STEPS:.0e} steps of dt = {self.dt:g} s, "
                             f"got {self.duration_s!r}")
        for key in ("theta_limit", "y_limit"):  # (inf: no limit)
            value = getattr(self, key)
            if not value > 0 or math.isnan(value):
                raise ValueError(f"{key}: must be > 0, got {value!r}")
        if self.log_dt is not None and not self.log_dt > 0:
            raise ValueError(f"log_dt: must be > 0 or null, got {self.log_dt!r}")
        ratio = self.Ts / self.dt
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ValueError(f"Ts: must be a whole multiple of the integration step dt={self.dt:g} s, "
                             f"got {self.Ts:g} s")

    @property
    def n_sub(self) -> int:
        """Integration steps per control period."""
        return int(round(self.Ts / self.dt))

    @property
    def n_steps(self) -> int:
        """Integration steps in the run (rounded to whole control periods)."""
        return int(round(self.duration_s / self.Ts)) * self.n_sub

    @property
    def log_every(self) -> int:
        """Integration steps between log rows (a multiple of n_sub)."""
        if self.log_dt is None:
            return self.n_sub
        periods = max(1, math.ceil(min(self.log_dt / self.Ts, 2.0 ** 52) - 1e-9))
        # Rarer than once per run is once per run (and keeps step counts in int64).
        periods = min(periods, self.n_steps // self.n_sub + 1)
        return periods * self.n_sub

    @property
    def segment_steps(self) -> int:
        """Integration steps between hand-overs to the log: segment_s / 2 (one
        segment computed while the previous one is written: a crash loses at
        most segment_s, :mod:`cpsmc.io.recorder`), at least one log row, at most
        the whole run."""
        half = 0.5 * min(self.segment_s, self.duration_s)
        periods = max(1, int(round(half / (self.log_every * self.dt))))
        return min(periods, self.n_steps // self.log_every + 1) * self.log_every


@dataclasses.dataclass
class RunResult:
    """What a run produced: status code, metrics, the log rows (``kernels.L_*``)."""

    status_code: int
    metrics: dict
    log: np.ndarray
    steps: int
    loop: Optional[object] = None  # the ControlLoop's LoopResult (engine=loop)


def fused_refusal(plant: Plant, controller: Controller, cart=None, estimator=None,
                  clock: str = "sim") -> Optional[str]:
    """Why the fused engine cannot run this loop, or None when it can
    (``clock``: the kind of clock the run asks for, sim or wall)."""
    if clock != "sim":
        return "the fused engine runs in simulated time (hal.clock=sim)"
    if not isinstance(plant, AnalyticPlant):
        return f"the fused engine runs the analytic plant (plant=ode), not {type(plant).__name__}"
    if estimator is not None or (cart is not None and getattr(cart, "sensors", None) is not None):
        return "the fused engine runs with ideal sensors (hal.sensors=ideal)"
    if cart is not None and not _plain_sim_cart(cart):
        return ("the fused engine runs a plain simulated cart (no hal.fault, hal.clock=sim, a hal.watchdog_s "
                "of at least a control period)")
    if not controller.compiled():
        return (f"controller {controller.name}'s law is plain Python, not numba-compiled: it runs "
                "in engine=loop (decorate the law with @numba.njit to run it fused)")
    return None


def _plain_sim_cart(cart) -> bool:
    """A SimCart whose motor driver never stops the motors between two commands
    (the watchdog is armed anew by each command, one period apart; a command
    due at the step the watchdog would trip comes first), with a transport
    latency and actuator lag the fused kernel has too."""
    from cpsmc.hal.sim import SimCart

    return type(cart) is SimCart and int(round(cart.watchdog_s / cart.plant.dt)) >= cart.settings.n_sub


def _actuator(cart) -> tuple[np.ndarray, np.ndarray]:
    """The fused kernel's ``actuator`` and ``in_transit`` arrays for ``cart``
    (None: the default cart, no latency and no lag), as the cart starts."""
    if cart is None:
        return np.zeros(3), np.zeros(0)
    return np.array([cart.lag_s, cart.lag_decay, 0.0]), np.zeros(cart.latency_periods)


def log_width(controller: Controller, sources=()) -> int:
    """Columns of a log row: the ``kernels.L_*`` ones, the controller's state,
    then each source's own (plant, observer)."""
    return kernels.N_LOG + controller.state_size() + sum(len(s.log_fields) for s in sources if s is not None)


def log_channels(sources, first: int = kernels.N_LOG) -> list[tuple[str, str, tuple, int]]:
    """(topic, title, fields, first column) of every source of extra log
    columns (a plant, an observer), laid out from column ``first`` on (after
    the ``kernels.L_*`` ones and the controller's state)."""
    out, col = [], first
    for src in sources:
        if src is not None and src.log_fields:
            out.append((src.log_topic, src.log_title, src.log_fields, col))
            col += len(src.log_fields)
    return out


def run_closed_loop(plant: Plant, controller: Controller, settings: RunSettings,
                    u_ref: float, sink: Optional[LogSink] = None, engine: str = "auto",
                    stop: Optional[Callable[[], bool]] = None, cart=None, estimator=None,
                    clock=None, loop_options: Optional[dict] = None,
                    on_skip: Optional[Callable[[float, int], None]] = None) -> RunResult:
    """Run one closed loop from the plant's current state for settings.duration_s.

    u_ref: the force that normalises u in ``energy_normalized`` (N).
    sink: called with each segment's log rows. stop: polled every period
    (fused: every segment); True ends the run with status aborted. cart: the
    :class:`cpsmc.hal.sim.SimCart` around ``plant`` (default: ideal sensors,
    no faults); estimator: makes the state from the cart's encoder and IMU
    (realistic sensors); clock: SimClock (default) or the wall clock;
    loop_options: more :class:`cpsmc.engine.control_loop.LoopSettings` fields
    (``sensor_timeout_periods``); on_skip(t, periods): a wall-clock loop
    woke that many periods late (:class:`cpsmc.engine.control_loop.LoopHooks`). Never raises for a fall or a divergence:
    those end the run with their status.
    """
    if engine not in ("auto", "fused", "loop"):
        raise ValueError(f"engine: must be auto, fused or loop, got {engine!r}")
    from cpsmc.hal.base import SimClock

    clock = clock or SimClock()
    refusal = fused_refusal(plant, controller, cart, estimator, clock.kind)
    fused = refusal is None if engine == "auto" else engine == "fused"
    if fused and refusal is not None:
        raise ValueError(f"engine: fused is not possible here: {refusal}")
    if abs(controller.Ts - settings.Ts) > 1e-12 * settings.Ts:
        raise ValueError(f"Ts: controller has {controller.Ts:g} s, settings {settings.Ts:g} s")
    if abs(plant.dt - settings.dt) > 1e-15:
        raise ValueError(f"dt: plant has {plant.dt:g} s, settings {settings.dt:g} s")
    if not fused:
        return _run_loop(plant, controller, settings, u_ref, sink, stop, cart, estimator, clock,
                         loop_options or {}, on_skip)

    metrics = MetricsAccumulator(settings.dt, settings.settle_band, settings.theta_limit, settings.y_limit)
    k_end = plant.k + settings.n_steps
    seg = settings.segment_steps
    sources = [plant] if plant.log_fields else []
    width = log_width(controller, sources)
    first_extra = kernels.N_LOG + controller.state_size()
    buffer = np.empty((seg // settings.log_every + 1, width))
    logs = []
    status = kernels.ST_RUNNING
    reason = None
    actuator = _actuator(cart)
    while plant.k < k_end and status == kernels.ST_RUNNING:
        if stop is not None and stop():
            reason = "stopped"
            break
        seg_end = min(k_end, plant.k + seg)
        rows, status = _fused_segment(plant, controller, settings, metrics, seg_end, buffer, actuator)
        if rows:
            chunk = buffer[:rows].copy()
            logs.append(chunk)
            if sink is not None:
                sink(chunk)
    final = np.empty((1, width))
    _write_state(final[0], controller)
    kernels.write_log_row(final[0], plant.t, plant.state, controller.diag,
                          plant.disturbance_at(plant.k), metrics.acc)
    _write_extras(final[0], sources, first_extra)
    logs.append(final)
    if sink is not None:
        sink(final)
    summary = metrics.summary(status, u_ref, reason)
    return RunResult(status, summary, np.concatenate(logs), plant.k)


def loop_settings(settings: RunSettings, **kwargs):
    """The :class:`cpsmc.engine.control_loop.LoopSettings` of a run's settings."""
    from cpsmc.engine.control_loop import LoopSettings

    return LoopSettings(Ts=settings.Ts, duration_s=settings.n_steps * settings.dt,
                        theta_limit=settings.theta_limit, settle_band=settings.settle_band,
                        y_limit=settings.y_limit, log_every=settings.log_every // settings.n_sub,
                        segment_periods=max(1, settings.segment_steps // settings.n_sub), **kwargs)


def _run_loop(plant, controller, settings, u_ref, sink, stop, cart, estimator, clock, options,
              on_skip=None) -> RunResult:
    """engine=loop: the one control loop (:mod:`cpsmc.engine.control_loop`) on a simulated cart."""
    from cpsmc.engine.control_loop import ControlLoop, LoopHooks
    from cpsmc.hal.sim import SimCart

    cart = cart or SimCart(plant, settings)
    loop = ControlLoop(cart, controller, loop_settings(settings, **options), clock, estimator=estimator,
                       hooks=LoopHooks(stop=stop, sink=sink, on_skip=on_skip))
    result = loop.run()
    summary = result.metrics.summary(result.status_code, u_ref, result.reason)
    return RunResult(result.status_code, summary, result.log, plant.k, loop=result)


def _fused_segment(plant: AnalyticPlant, controller: Controller, settings: RunSettings,
                   metrics: MetricsAccumulator, seg_end: int, buffer: np.ndarray, actuator):
    s = controller.surface
    k, rows, status = controller.kernels().closed_loop_segment(
        plant.x, plant.k, seg_end, settings.n_sub, settings.dt, *plant.event_args(),
        controller.gains, controller.state, s.S, s.Keq, s.inv_b,
        controller.u_limit, controller.diag, metrics.acc, metrics.settle_band,
        metrics.theta_limit, metrics.y_limit, settings.log_every, buffer, *actuator)
    plant.k = k
    return rows, status


def _write_state(row: np.ndarray, controller: Controller) -> None:
    """The controller's state into its log columns (as the fused kernel does)."""
    row[kernels.N_LOG:kernels.N_LOG + len(controller.state)] = controller.state


def _write_extras(row: np.ndarray, sources, col: int) -> None:
    for src in sources:
        n = len(src.log_fields)
        src.write_log_extra(row[col:col + n])
        col += n
