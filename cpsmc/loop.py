"""The control loop in wall-clock time (HIL and hardware): sense → estimate →
control → actuate at a fixed period, with deadline, jitter and latency
statistics and a safe stop.

Each period k starts at t0 + k·Ts: the loop sends Sync, waits (at most
``sync_wait`` of a period) for the cart's encoder and IMU frames, estimates,
runs the controller, turns its force into axle voltages (the drivetrain) and
sends them. Statistics (the ``loop`` object of metrics.json):

====================  =========================================================
period_s              Ts
missed_deadlines      periods whose command left after the period had ended
jitter_p99_s          99th percentile of |wake-up − scheduled start|
latency_p99_s         99th percentile of command sent − sensor frame received
stale_periods         periods that ran on the previous sensor frames (none
                      arrived in time, even after the retry)
====================  =========================================================

``busy_wait``: spin through the period instead of sleeping and polling the
bus without blocking. A sleeping thread on a virtual machine can wake
milliseconds late; a spinning one does not, at the price of one core. The
cart must then be in another process (a spinning thread holds the GIL).

A Sync or sensor frame lost on the way costs one retry (a second Sync at
``sync_wait``, waiting until :func:`compute_reserve` before the period's end: the
rest is kept for estimating, controlling and sending, so a late frame costs
a period on the previous reading, not a deadline). Safety on the controller side:
sensor data older than ``sensor_timeout_periods`` periods at a period's start →
motors to zero, EmergencyStop, status aborted; no MotorStatus for 5 periods
(at least 30 ms) → the same; |θ̂| past the limit →
motors to zero, status fell; ``stop()`` true (Ctrl-C, SIGTERM) → motors to zero,
status aborted. The motors are zeroed on every way out.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import threading
from typing import Callable, Optional

import numpy as np

from cpsmc import kernels
from cpsmc.drivetrain import Drivetrain
from cpsmc.hal.base import Clock, Encoder, Imu, Motor
from cpsmc.hal.can import CanLink
from cpsmc.hal.estimator import StateEstimator
from cpsmc.hal.protocol import CONTROLLER_STATE, STOP_REASON, STOP_SOURCE
from cpsmc.metrics import MetricsAccumulator

SENSOR_FRAMES = {"EncoderFeedback", "ImuFeedback"}
REASON_CONTROLLER_ABORT = STOP_REASON["ControllerAbort"]
REASON_STALE, REASON_ANGLE = STOP_REASON["StaleSensors"], STOP_REASON["AngleLimit"]
SOURCE_CONTROLLER = STOP_SOURCE["Controller"]
RUNNING = CONTROLLER_STATE["Running"]


def compute_reserve(Ts: float) -> float:
    """The end of a period kept for estimate, control and commands (s): a
    fifth of it, and at least 0.3 ms (what a cycle takes at worst here)."""
    return max(0.2 * Ts, 3e-4)


@dataclasses.dataclass
class LoopResult:
    status_code: int
    reason: Optional[str]
    metrics: MetricsAccumulator
    log: np.ndarray
    loop: dict
    cycles: int


class RealTimeLoop:
    def __init__(self, link: CanLink, motor: Motor, encoder: Encoder, imu: Imu,
                 estimator: StateEstimator, controller, drivetrain: Drivetrain, Ts: float,
                 duration_s: float, theta_limit: float = math.pi / 2, settle_band: float = 0.005,
                 sensor_timeout_periods: float = 2.0, sync_wait: float = 0.5,
                 clock: Optional[Clock] = None, stop: Optional[Callable[[], bool]] = None,
                 sink: Optional[Callable[[np.ndarray], None]] = None, segment_periods: int = 100,
                 connect_timeout_s: float = 10.0, on_start: Optional[Callable[[float], None]] = None,
                 die_at_s: Optional[float] = None, busy_wait: bool = False,
                 idle: Optional[Callable[[float], None]] = None,
                 gate: Optional[threading.Event] = None):
        self.link, self.motor, self.encoder, self.imu = link, motor, encoder, imu
        self.estimator, self.controller, self.drivetrain = estimator, controller, drivetrain
        self.Ts, self.duration_s, self.theta_limit = Ts, duration_s, theta_limit
        self.sensor_timeout = sensor_timeout_periods * Ts
        self.sync_wait = sync_wait * Ts
        self.retry_wait = max(self.sync_wait, Ts - compute_reserve(Ts))
        self.sync_retries = 0
        self.clock = clock or (Clock(spin_s=math.inf) if busy_wait else Clock())
        link.spin = busy_wait
        self.stale_periods = 0
        self.stop = stop or (lambda: False)
        self.sink = sink
        self.segment_periods = segment_periods
        self.connect_timeout_s = connect_timeout_s
        self.on_start = on_start      # called with t0 when the clock starts (fault injection)
        self.die_at_s = die_at_s      # injected fault: the controller dies (stops sending) then
        self.idle = idle              # background work in a period's idle end, given its deadline
        self.gate = gate              # cleared from a period's start until its command is out
        self.motor_timeout = max(5 * Ts, 0.03)
        self.metrics = MetricsAccumulator(Ts, settle_band=settle_band, theta_limit=theta_limit)
        self.row_width = kernels.N_LOG + len(controller.state)  # log rows: base, then the controller's state
        self.t0 = self.clock.now()  # the run's start, set again when the clock starts

    def _warm_up(self) -> None:
        """Run every code path of a cycle once before the clock starts (numba
        loads its compiled kernels on first call: milliseconds a 1 kHz loop
        does not have), then restore the controller and estimator."""
        import copy

        ctrl_state, diag = self.controller.state.copy(), self.controller.diag.copy()
        estimator = copy.deepcopy(self.estimator)
        x = np.zeros(4)
        u = self.controller.update(x)
        kernels.saturate_and_record(u, self.controller.u_limit, self.controller.diag,
                                    np.zeros(kernels.N_ACC))
        self.drivetrain.voltages(u, np.zeros(2))
        kernels.accumulate_step(np.zeros(kernels.N_ACC), 0.0, 0.0, x, 0.0, self.Ts, 0.005)
        kernels.write_log_row(np.empty(self.row_width), 0.0, x, diag, 0.0, np.zeros(kernels.N_ACC))
        self.controller.state[:] = ctrl_state
        self.controller.diag[:] = diag
        self.estimator = estimator

    def _wait_for_cart(self) -> Optional[str]:
        """Bring-up before the clock starts: wait for the cart's heartbeat, then
        for its answer to a first Sync (which starts the cart's physics), each
        within connect_timeout_s. Returns None, or why the cart is not there.
        The first answer of a cold node is the slowest; it is not one of the
        loop's periods."""
        link = self.link
        deadline = self.clock.now() + self.connect_timeout_s
        while link.take("HeartbeatCart") is None:
            if self.stop():  # Ctrl-C or SIGTERM during bring-up: no need to wait it out
                return "stopped"
            if self.clock.now() >= deadline:
                return f"no cart on the bus (no HeartbeatCart within {self.connect_timeout_s:g} s)"
            link.poll(0.01)
        link.send("Sync", PeriodUs=int(round(self.Ts * 1e6)))
        deadline = self.clock.now() + self.connect_timeout_s
        while not link.wait_for(SENSOR_FRAMES, min(deadline, self.clock.now() + 0.05)):
            if self.stop():
                return "stopped"
            if self.clock.now() >= deadline:
                return f"the cart sent no sensor frames within {self.connect_timeout_s:g} s of a Sync"
        self.encoder.read()  # the cart's state at bring-up: the loop's readings start here
        self.imu.read()
        return None

    def _abort(self, reason_code: int) -> None:
        self.motor.stop(self.clock.now())
        self.link.send("EmergencyStop", Reason=reason_code, Source=SOURCE_CONTROLLER)

    def run(self) -> LoopResult:
        Ts, link, clock = self.Ts, self.link, self.clock
        n_cycles = int(round(self.duration_s / Ts))
        rows, log = [], []
        jitter, latency = [], []
        missed = 0
        status, reason = kernels.ST_RUNNING, None
        acc = self.metrics.acc
        x_prev = None
        period_us = int(round(Ts * 1e6))
        heartbeat_every = max(1, int(round(0.1 / Ts)))  # HeartbeatController: 100 ms
        idle_margin = max(0.1 * Ts, 1e-4)  # idle work stops this long before the next period
        k = 0
        self._warm_up()
        absent = self._wait_for_cart()
        if absent is not None:
            self.motor.stop(clock.now())
            self.t_end = clock.now()
            loop = {"period_s": Ts, "cycles": 0, "missed_deadlines": 0, "jitter_p99_s": None,
                    "latency_p99_s": None}
            return LoopResult(kernels.ST_RUNNING, absent, self.metrics,
                              np.empty((0, self.row_width)), loop, 0)
        t0 = self.t0 = clock.now() + 0.01
        # No cyclic garbage collection inside the loop: a full collection can
        # stall for tens of ms. Reference counting still frees almost everything;
        # collections run again when the loop ends.
        gc_was_enabled = gc.isenabled()
        gc.disable()
        if self.on_start is not None:
            self.on_start(t0)
        died = False
        last_status = t0
        try:
            for k in range(n_cycles):
                t_sched = t0 + k * Ts
                wake = clock.sleep_until(t_sched)
                if self.gate is not None:
                    self.gate.clear()  # no log writing while sensing, computing, commanding
                jitter.append(abs(wake - t_sched))
                if self.stop():
                    status, reason = kernels.ST_RUNNING, "stopped"
                    self._abort(REASON_CONTROLLER_ABORT)
                    break
                if self.die_at_s is not None and k * Ts >= self.die_at_s:
                    died = True  # a dead controller sends nothing more, not even a stop
                    status, reason = kernels.ST_RUNNING, "controller died (injected)"
                    break
                link.send("Sync", PeriodUs=period_us)
                if not link.wait_for(SENSOR_FRAMES, t_sched + self.sync_wait):
                    # A lost Sync or sensor frame: ask once more, while the period allows.
                    self.sync_retries += 1
                    link.send("Sync", PeriodUs=period_us)
                    if not link.wait_for(SENSOR_FRAMES, t_sched + self.retry_wait):
                        self.stale_periods += 1
                link.poll(0.0)
                if link.take("EmergencyStop") is not None:
                    status, reason = kernels.ST_RUNNING, "emergency stop from the cart"
                    self.motor.stop(clock.now())
                    break
                enc, imu = self.encoder.read(), self.imu.read()
                now = clock.now()
                # Age at the period's start: what the loop had when the period began.
                age = max(self.encoder.age(t_sched), self.imu.age(t_sched))
                if link.take("MotorStatusFront") is not None:
                    last_status = now
                if now - last_status > self.motor_timeout:
                    status, reason = kernels.ST_RUNNING, "motor driver silent"
                    self._abort(REASON_CONTROLLER_ABORT)
                    break
                if enc is None or imu is None or age > self.sensor_timeout:
                    status, reason = kernels.ST_RUNNING, "stale sensor data"
                    self._abort(REASON_STALE)
                    break
                x = self.estimator.update(enc, imu)
                row = np.empty(self.row_width)
                row[kernels.N_LOG:] = self.controller.state  # the state this period starts from
                u = self.controller.update(x)
                u = kernels.saturate_and_record(u, self.controller.u_limit, self.controller.diag, acc)
                volts = self.drivetrain.voltages(u, np.full(2, x[3] / self.drivetrain.wheel_radius))
                self.motor.command(volts, now)
                t_cmd = clock.now()
                if self.gate is not None:
                    self.gate.set()
                latency.append(t_cmd - self.imu.latest_rx)
                if t_cmd > t_sched + Ts:
                    missed += 1
                kernels.write_log_row(row, k * Ts, x, self.controller.diag, 0.0, acc)
                rows.append(row)
                if x_prev is not None:
                    kernels.accumulate_step(acc, x_prev[0], x_prev[2], x, u, Ts, self.metrics.settle_band)
                x_prev = x.copy()
                if abs(x[0]) > self.theta_limit or not np.all(np.isfinite(x)):
                    status = kernels.ST_FELL if np.all(np.isfinite(x)) else kernels.ST_DIVERGED
                    self._abort(REASON_ANGLE)
                    break
                if self.sink is not None and len(rows) >= self.segment_periods:
                    block = np.array(rows)
                    log.append(block)
                    self.sink(block)
                    rows = []
                if (k + 1) % heartbeat_every == 0:
                    link.send("HeartbeatController", State=RUNNING, UptimeMs=int((now - t0) * 1000) % 2**32)
                if self.idle is not None:  # e.g. encoding the log's frames, done before the next wake
                    self.idle(t_sched + Ts - idle_margin)
        finally:
            if self.gate is not None:
                self.gate.set()
            self.t_end = clock.now()
            if not died:
                self.motor.stop(clock.now())  # every way out: motors to zero
            if gc_was_enabled:
                gc.enable()
        if rows:
            block = np.array(rows)
            log.append(block)
            if self.sink is not None:
                self.sink(block)
        full = np.concatenate(log) if log else np.empty((0, self.row_width))
        cycles = len(full)  # completed periods: each logged one row
        loop = {
            "period_s": Ts,
            "cycles": cycles,
            "missed_deadlines": missed,
            "jitter_p99_s": float(np.percentile(jitter, 99)) if jitter else None,
            "jitter_max_s": float(np.max(jitter)) if jitter else None,
            "latency_p99_s": float(np.percentile(latency, 99)) if latency else None,
            "latency_max_s": float(np.max(latency)) if latency else None,
            "sync_retries": self.sync_retries,
            "stale_periods": self.stale_periods,
            "frames_sent": int(sum(link.sent.values())),
            "frames_received": int(sum(link.received.values())),
            "frames_rejected": dict(link.protocol.rejected),
        }
        return LoopResult(status, reason, self.metrics, full, loop, cycles)
