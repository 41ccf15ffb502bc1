"""The one control loop: simulated cart or real one, simulated time or wall clock.

Per period k, starting at t0 + k·Ts on the loop's clock:

    read → safety checks → estimate → control → drivetrain → write → log

:class:`ControlLoop` owns the cart's lifecycle (:mod:`cpsmc.hal.interface`:
activate, read/write once per period, estop, deactivate) and knows nothing
of how the cart is reached (no bus, no protocol). Its clock is simulated
(:class:`cpsmc.hal.base.SimClock`: as fast as the machine goes,
deterministic) or the wall clock (:class:`cpsmc.hal.base.Clock`: sleep or
spin, with deadline, jitter and latency statistics).

Safety, checked every period, the same on every backend:

=====================  ========================================================
check                  what ends the run (motors to zero on every way out)
=====================  ========================================================
stop request           ``stop()`` true (Ctrl-C, SIGTERM) → EmergencyStop
                       (ControllerAbort), aborted "stopped"
cart's own stop        the cart reports an emergency stop → aborted
stale sensors          more than ``sensor_timeout_periods`` consecutive periods
                       whose request the sensors did not answer →
                       EmergencyStop (StaleSensors), aborted "stale sensor data"
silent motor driver    no motor status for ``motor_timeout_s`` → EmergencyStop
                       (ControllerAbort), aborted "motor driver silent"
angle limit            |θ̂| > theta_limit (or a non-finite estimate) →
                       EmergencyStop (AngleLimit), fell (diverged)
=====================  ========================================================

Staleness is judged on the sensors' answers to the loop's own requests, not
on a wall-clock age: a controller that wakes late (a machine hiccup) skips
the periods it slept through (counted as missed deadlines) and asks again;
the answer to that request is fresh. Only a cart that stops answering
accumulates unanswered periods.

Statistics (the ``loop`` object of metrics.json, wall clock):

====================  =========================================================
period_s              Ts
missed_deadlines      periods whose command left after the period had ended,
                      and periods skipped after a late wake-up
skipped_periods       periods slept through (the loop woke a period or more late)
jitter_p99_s          99th percentile of |wake-up − scheduled start|
latency_p99_s         99th percentile of command sent − sensors received
stale_periods         periods that ran on the previous sensor readings
====================  =========================================================
"""

from __future__ import annotations

import dataclasses
import gc
import math
from typing import Callable, Optional

import numpy as np

from cpsmc.core.metrics import MetricsAccumulator
from cpsmc.hal.interface import CartInterface, ControllerDied, StopReason
from cpsmc.numerics import kernels

REASON_CONTROLLER_ABORT = int(StopReason.ControllerAbort)
REASON_STALE, REASON_ANGLE = int(StopReason.StaleSensors), int(StopReason.AngleLimit)
STALE = "stale sensor data"
MOTOR_SILENT = "motor driver silent"
CART_STOP = "emergency stop from the cart"
TAKEN_OVER = "session taken over"
DIED = "controller died (injected)"


@dataclasses.dataclass(frozen=True)
class LoopSettings:
    """The loop's numbers (s, rad, m).

    Ts: control period; duration_s: run length (whole periods);
    theta_limit: |θ̂| that ends the run as fallen; settle_band, y_limit: the
    metrics of an estimate; sensor_timeout_periods: unanswered periods
    tolerated; motor_timeout_s: silence of the motor driver tolerated (None:
    five periods, at least 30 ms: the driver reports every 10 ms);
    log_every: periods between log rows; segment_periods: periods between
    hand-overs to the log; start_delay_s: from activation to the first period
    (wall clock: time to get the first period right).
    """

    Ts: float
    duration_s: float
    theta_limit: float = math.pi / 2
    settle_band: float = 0.005
    y_limit: float = math.inf
    sensor_timeout_periods: float = 2.0
    motor_timeout_s: Optional[float] = None
    log_every: int = 1
    segment_periods: int = 100
    start_delay_s: float = 0.0

    @property
    def n_periods(self) -> int:
        return int(round(self.duration_s / self.Ts))

    @property
    def motor_timeout(self) -> float:
        return max(5 * self.Ts, 0.03) if self.motor_timeout_s is None else self.motor_timeout_s


@dataclasses.dataclass
class LoopHooks:
    """Where the loop's data go, and what it polls: all optional.

    stop(): polled every period; sink(rows): each segment's log rows;
    on_start(t0): the clock started; idle(deadline): background work in a
    period's idle end (wall clock); gate: a threading.Event cleared from a
    period's start until its command is out (the log writer waits on it);
    on_skip(t, periods): the loop woke ``periods`` whole periods late and
    resumes at log time ``t`` (s): those periods have no log row."""

    stop: Optional[Callable[[], bool]] = None
    sink: Optional[Callable[[np.ndarray], None]] = None
    on_start: Optional[Callable[[float], None]] = None
    idle: Optional[Callable[[float], None]] = None
    gate: Optional[object] = None
    on_skip: Optional[Callable[[float, int], None]] = None


@dataclasses.dataclass
class LoopResult:
    status_code: int
    reason: Optional[str]
    metrics: MetricsAccumulator
    log: np.ndarray
    loop: dict
    cycles: int
    t0: float = 0.0
    t_end: float = 0.0


class EstimateLog:
    """The estimator's log columns (``/estimate/state``): estimate and readings."""

    log_topic = "/estimate/state"
    log_title = "cpsmc.Estimate"
    log_fields = (("theta", "estimated pendulum angle, rad"), ("dtheta", "estimated rate, rad/s"),
                  ("y", "estimated cart position, m"), ("dy", "estimated cart velocity, m/s"),
                  ("gyro", "gyro reading, rad/s"), ("accel_t", "accelerometer, tangential, m/s^2"),
                  ("accel_u", "accelerometer, axial, m/s^2"), ("counts", "encoder counts"))

    def __init__(self, estimator):
        self.estimator = estimator
        self.frame = None

    def write_log_extra(self, row: np.ndarray) -> None:
        row[:4] = self.estimator.x
        f = self.frame
        if f is None or f.encoder is None or f.imu is None:
            row[4:] = np.nan
            return
        row[4:] = (f.imu.gyro, f.imu.accel_t, f.imu.accel_u, f.encoder.counts)


def log_sources(cart: CartInterface, estimate_log: Optional[EstimateLog]) -> list:
    """The sources of extra log columns, in column order: the cart's, then the estimator's."""
    return [*cart.log_sources, *([estimate_log] if estimate_log is not None else [])]


class ControlLoop:
    """One run of ``controller`` on ``cart`` (see the module doc).

    estimator: makes the state from encoder and IMU (None: the frame's
    full-state reading); clock: SimClock or Clock."""

    def __init__(self, cart: CartInterface, controller, settings: LoopSettings, clock,
                 estimator=None, hooks: Optional[LoopHooks] = None):
        self.cart, self.controller, self.settings, self.clock = cart, controller, settings, clock
        self.estimator = estimator
        self.hooks = hooks or LoopHooks()
        self.estimate_log = EstimateLog(estimator) if estimator is not None else None
        self.sources = log_sources(cart, self.estimate_log)
        self.first_extra = kernels.N_LOG + controller.state_size()
        self.row_width = self.first_extra + sum(len(s.log_fields) for s in self.sources)
        self.wall = getattr(clock, "kind", "wall") == "wall"

    def _warm_up(self, cycles: int = 200) -> None:
        """Run a cycle's code ``cycles`` times before the clock starts, on
        made-up readings and sending nothing, then restore the controller and
        estimator: numba loads its kernels on first call, and CPython
        specialises its bytecode over the first calls, milliseconds a 1 kHz
        loop does not have in its first periods."""
        import copy

        from cpsmc.hal.sensors import EncoderReading, ImuReading

        ctrl = self.controller
        ctrl_state, diag = ctrl.state.copy(), ctrl.diag.copy()
        saved = copy.deepcopy(self.estimator)
        acc = np.zeros(kernels.N_ACC)
        row = np.empty(self.row_width)
        drive = copy.deepcopy(self.cart.drivetrain)
        x = np.zeros(4)
        for i in range(cycles):
            if self.estimator is not None:
                x = self.estimator.update(EncoderReading(i, 0.0), ImuReading(0.0, 0.0, 9.81, 0.0)).copy()
            u = ctrl.update(x)
            u = kernels.saturate_and_record(u, ctrl.u_limit, ctrl.diag, acc)
            drive.command(u, None, x)
            kernels.accumulate_step(acc, 0.0, 0.0, x, 0.0, self.settings.Ts, 0.005)
            kernels.write_log_row(row, 0.0, x, ctrl.diag, 0.0, acc)
        ctrl.state[:] = ctrl_state
        ctrl.diag[:] = diag
        self.estimator = saved
        if self.estimate_log is not None:
            self.estimate_log.estimator = saved

    def _write_extras(self, row: np.ndarray) -> None:
        col = self.first_extra
        for src in self.sources:
            n = len(src.log_fields)
            src.write_log_extra(row[col:col + n])
            col += n

    def run(self) -> LoopResult:
        s, cart, clock, ctrl, hooks = self.settings, self.cart, self.clock, self.controller, self.hooks
        Ts, n_periods = s.Ts, s.n_periods
        stop = hooks.stop or (lambda: False)
        cart.configure()
        if self.wall:
            self._warm_up()
        absent = cart.activate(clock.now())
        if absent is not None:
            cart.deactivate(clock.now())
            t = clock.now()
            return LoopResult(kernels.ST_RUNNING, absent, MetricsAccumulator(Ts),
                              np.empty((0, self.row_width)), self._stats([], [], 0, 0, 0, 0), 0, t, t)
        t0 = clock.now() + s.start_delay_s
        cart.arm(t0)
        if hooks.on_start is not None:
            hooks.on_start(t0)
        truth = cart.true_metrics is not None
        metrics = cart.true_metrics if truth else MetricsAccumulator(Ts, s.settle_band, s.theta_limit, s.y_limit)
        acc = metrics.acc
        rows_per_segment = max(1, s.segment_periods // s.log_every)
        buffer = np.empty((rows_per_segment, self.row_width))
        rows, logs = 0, []
        jitter, latency = [], []
        missed = skipped = stale = cycles = 0
        unanswered = 0
        status, reason = kernels.ST_RUNNING, None
        frame = None
        x_prev = None
        last_status = None  # the driver's silence counts from the first period that runs
        died = False
        idle_margin = max(0.1 * Ts, 1e-4)
        gate = hooks.gate
        # No cyclic garbage collection inside a wall-clock loop: a full
        # collection can stall for tens of ms. Reference counting still frees
        # almost everything; collections run again when the loop ends.
        gc_was_enabled = gc.isenabled()
        if self.wall:
            gc.disable()
        k = 0
        t_sched = t0
        try:
            while k < n_periods:
                t_sched = t0 + k * Ts
                wake = clock.sleep_until(t_sched)
                late = wake - t_sched
                if late >= Ts:
                    # Slept through whole periods (the controller's own stall):
                    # they are missed, not run back to back on old deadlines.
                    behind = min(int(late // Ts), n_periods - k)  # never past the run's end
                    skipped += behind
                    missed += behind
                    k += behind
                    if hooks.on_skip is not None:
                        hooks.on_skip(k * Ts, behind)
                    continue
                if gate is not None:
                    gate.clear()  # no log writing while sensing, computing, commanding
                jitter.append(late)
                if stop():
                    reason = "stopped"
                    cart.estop(REASON_CONTROLLER_ABORT, clock.now())
                    break
                frame = cart.read(t_sched)
                if frame.status != kernels.ST_RUNNING:
                    status = frame.status
                    break
                if frame.cart_stop is not None:
                    reason = CART_STOP
                    break
                if frame.takeover is not None:  # another node has the cart: stop it, safely
                    reason = f"{TAKEN_OVER}: {frame.takeover}"
                    cart.estop(REASON_CONTROLLER_ABORT, clock.now())
                    break
                now = clock.now()
                if frame.fresh:
                    unanswered = 0
                else:
                    unanswered += 1
                    stale += 1
                if last_status is None:  # (a stall before it is the controller's, not the driver's)
                    last_status = now
                if frame.motor_status_rx is not None:
                    last_status = max(last_status, frame.motor_status_rx)
                if now - last_status > s.motor_timeout + 1e-9:  # (1e-9: sim times are sums of periods)
                    reason = MOTOR_SILENT
                    cart.estop(REASON_CONTROLLER_ABORT, now)
                    break
                no_reading = frame.state is None and (frame.encoder is None or frame.imu is None)
                if no_reading or unanswered > s.sensor_timeout_periods:
                    reason = STALE
                    cart.estop(REASON_STALE, now)
                    break
                if self.estimator is None:
                    x = frame.state
                else:
                    x = self.estimator.update(frame.encoder, frame.imu).copy()
                    self.estimate_log.frame = frame
                logged = k % s.log_every == 0
                if logged:
                    row = buffer[rows]
                    row[kernels.N_LOG:self.first_extra] = ctrl.state  # the state this period starts from
                u = ctrl.update(x)
                u = kernels.saturate_and_record(u, ctrl.u_limit, ctrl.diag, acc)
                cart.write(cart.drivetrain.command(u, frame, x), clock.now())
                t_cmd = clock.now()
                if gate is not None:
                    gate.set()
                cycles += 1
                if self.wall:
                    latency.append(t_cmd - frame.sensor_rx)
                    if t_cmd > t_sched + Ts:
                        missed += 1
                if logged:
                    if truth:
                        kernels.write_log_row(row, frame.truth_t, frame.truth, ctrl.diag, frame.f_ext, acc)
                    else:
                        kernels.write_log_row(row, k * Ts, x, ctrl.diag, 0.0, acc)
                    self._write_extras(row)
                    rows += 1
                if not truth:
                    if x_prev is not None:
                        kernels.accumulate_step(acc, x_prev[0], x_prev[2], x, u, Ts, s.settle_band)
                    x_prev = x.copy()
                if abs(x[0]) > s.theta_limit or not np.isfinite(x).all():
                    status = kernels.ST_FELL if np.isfinite(x).all() else kernels.ST_DIVERGED
                    cart.estop(REASON_ANGLE, clock.now())
                    break
                if rows == rows_per_segment:
                    logs.append(self._flush(buffer, rows))
                    rows = 0
                if self.wall and hooks.idle is not None:  # e.g. encoding the log's frames
                    hooks.idle(t_sched + Ts - idle_margin)
                k += 1
            else:
                t_sched = t0 + n_periods * Ts
        except ControllerDied:
            died = True
            reason = DIED
        finally:
            if gate is not None:
                gate.set()
            t_end = clock.now()
            if gc_was_enabled:
                gc.enable()
            if not died:
                if truth and (frame is None or frame.status == kernels.ST_RUNNING):
                    frame = cart.read(t_sched)  # the simulated world to the run's end, driven
                cart.stop_motors(clock.now())  # every way out: motors to zero
        if reason in (STALE, MOTOR_SILENT):  # the motors are off: was it the data, or the whole cart?
            reason = cart.silent(t_end) or reason
        if died:
            # A dead controller sends nothing: give the cart's watchdog the
            # time it needs to act.
            until = t_end + 4 * cart.watchdog_s
            clock.sleep_until(until)
            cart.idle(until)
            if truth:
                frame = cart.read(until)
        if rows:
            logs.append(self._flush(buffer, rows))
        if truth and frame is not None:
            # The simulated world's state at the end: the log's last row.
            if frame.status != kernels.ST_RUNNING and status == kernels.ST_RUNNING and reason is None:
                status = frame.status
            final = np.empty((1, self.row_width))
            final[0, kernels.N_LOG:self.first_extra] = ctrl.state
            kernels.write_log_row(final[0], frame.truth_t, frame.truth, ctrl.diag, frame.f_ext, acc)
            self._write_extras(final[0])
            logs.append(self._flush(final, 1))
        if not died:  # a dead controller releases nothing: it is gone
            cart.deactivate(clock.now())
        full = np.concatenate(logs) if logs else np.empty((0, self.row_width))
        loop = self._stats(jitter, latency, missed, skipped, stale, cycles)
        return LoopResult(status, reason, metrics, full, loop, cycles, t0, t_end)

    def _flush(self, buffer: np.ndarray, rows: int) -> np.ndarray:
        chunk = buffer[:rows].copy()
        if self.hooks.sink is not None:
            self.hooks.sink(chunk)
        return chunk

    def _stats(self, jitter, latency, missed, skipped, stale, cycles) -> dict:
        def p99(v):
            return float(np.percentile(v, 99)) if v else None

        return {
            "clock": "wall" if self.wall else "sim",
            "period_s": self.settings.Ts,
            "cycles": cycles,
            "missed_deadlines": missed,
            "skipped_periods": skipped,
            "jitter_p99_s": p99(jitter) if self.wall else None,
            "jitter_max_s": (float(np.max(jitter)) if jitter else None) if self.wall else None,
            "latency_p99_s": p99(latency),
            "latency_max_s": float(np.max(latency)) if latency else None,
            "stale_periods": stale,
        }
