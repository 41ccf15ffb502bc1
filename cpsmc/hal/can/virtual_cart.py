"""The virtual cart: the motor driver, encoder and IMU nodes of a real cart,
played on a CAN bus around a simulated plant (ode or pymunk) in real time.

Firmware-like behaviour:

==================  ==========================================================
Sync (0x010)        the controller's period start: catch the physics up to
                    now, sample encoder and IMU, send both at once (the
                    physics starts at the first Sync: until then the
                    pendulum is held at x0); PeriodUs 0 is a probe of
                    bring-up: answered, the physics not started
MotorCommand*       CRC and alive counter checked (bad → rejected, counted
                    and reported in MotorStatus.Rejected); applied only when
                    its SessionId is the session the cart serves (else
                    rejected as foreign_session); the voltage is clamped to
                    V_max and held
watchdog            no valid command for ``watchdog_s`` (50 ms) → motors off,
                    state Watchdog, until a valid command arrives
track limit         |y| > ``track_limit_m`` → motors off, EmergencyStop
                    frame (reason TrackLimit), state EmergencyStop (latched)
EmergencyStop       from the controller: motors off, latched
cart fault          an exception in the cart's own period (a frame it cannot
                    handle, a plant that fails): motors off, EmergencyStop
                    frame (reason CartFault), latched; the cart keeps serving
                    (heartbeats, the next session), as a motor driver's
                    firmware that traps a fault does
Session Open        a controller takes the cart (refused, SessionAck Busy,
                    while another holds it); the expected alive counters
                    start afresh; a latched stop is released (not an
                    Operator stop; the track limit once back within it);
                    ResetPhysics: the plant returns to x0 and is held there
                    until the session's first Sync
Session Close       the holder releases the cart: motors off, state Off;
                    also when the holder's heartbeat is silent for 1 s
MotorStatus*        every 10 ms; HeartbeatCart every 100 ms
==================  ==========================================================

The core (:meth:`VirtualCart.handle`, :meth:`VirtualCart.tick`) takes the time
as an argument, so tests drive it deterministically; :meth:`VirtualCart.run`
is the real-time loop. The analytic plant takes a force: the cart turns the
axle voltages into it with the same DC-motor model the rigid-body plant has.
"""

from __future__ import annotations

import math
import threading
from typing import Optional

import numpy as np

from cpsmc.core.drivetrain import DCMotor
from cpsmc.core.metrics import MetricsAccumulator
from cpsmc.hal.can.cart import SENSOR_FRAMES, CanLink
from cpsmc.hal.can.protocol import SESSION_COMMAND, SESSION_RESULT, STOP_REASON, STOP_SOURCE
from cpsmc.hal.driver import ESTOP, OFF, RUNNING, WATCHDOG, MotorDriver  # noqa: F401 (OFF, WATCHDOG: the cart's states, for its users)
from cpsmc.hal.sensors import SimSensors
from cpsmc.numerics import kernels

REASON_TRACK_LIMIT, REASON_WATCHDOG = STOP_REASON["TrackLimit"], STOP_REASON["Watchdog"]
SOURCE_CART = STOP_SOURCE["Cart"]
REASON_OPERATOR = STOP_REASON["Operator"]
REASON_CART_FAULT = STOP_REASON["CartFault"]
OPEN, CLOSE = SESSION_COMMAND["Open"], SESSION_COMMAND["Close"]
SESSION_TIMEOUT_S = 1.0  # the holder's heartbeat silent this long: the session ends


class VirtualCart:
    """A simulated cart behind a :class:`CanLink` (node CART)."""

    def __init__(self, plant, link: CanLink, sensors: SimSensors, motor: DCMotor,
                 wheel_radius: float, track_limit_m: float = 2.0, watchdog_s: float = 0.05,
                 status_period_s: float = 0.01, heartbeat_period_s: float = 0.1):
        self.plant, self.link, self.sensors = plant, link, sensors
        self.motor, self.wheel_radius = motor, wheel_radius
        self.track_limit_m = track_limit_m
        self.status_period_s, self.heartbeat_period_s = status_period_s, heartbeat_period_s
        self.driver = MotorDriver(watchdog_s)
        self.volts = np.zeros(2)
        self.current = np.zeros(2)
        self.t0: Optional[float] = None
        self.t_physics0: Optional[float] = None  # set by the first Sync
        self.metrics = MetricsAccumulator(plant.dt, theta_limit=math.inf)
        self.plant_status = kernels.ST_RUNNING
        self._next_status = self._next_heartbeat = 0.0
        self.overruns = 0
        self.holder: Optional[int] = None        # the session holding the cart
        self.holder_heard: Optional[float] = None  # when its heartbeat (or any frame) last came
        self.sessions = 0
        self.faults: list[str] = []  # the first exception of each CartFault stop
        self.fault_count = 0         # every exception of its periods

    # --- the motor driver's state (cpsmc.hal.driver) ------------------------------------
    @property
    def state(self) -> int:
        return self.driver.state

    @property
    def stop_reason(self) -> Optional[int]:
        """Why a latched EmergencyStop is on (a StopReason code)."""
        return self.driver.stop_reason

    @property
    def events(self) -> list[tuple[float, str]]:
        """(clock time s, what) of each change of state, session and fault."""
        return self.driver.events

    # --- the cart's core, time given --------------------------------------------------
    def warm_up(self) -> None:
        """Load every compiled kernel a physics step uses, touching no state
        (numba loads them on first call: milliseconds a 1 kHz link cannot wait)."""
        acc = np.zeros(kernels.N_ACC)
        x = self.plant.state
        kernels.accumulate_step(acc, 0.0, 0.0, x, 0.0, self.plant.dt, 0.005)
        kernels.check_status(x, math.pi, math.inf)
        self.plant.advance(0.0, 0, MetricsAccumulator(self.plant.dt))
        self.plant.accelerations()

    def start(self, now: float) -> None:
        self.t0 = now
        self._next_status = now
        self._next_heartbeat = now

    def handle(self, name: str, signals: dict, now: float) -> None:
        """React to one valid frame received at ``now``."""
        if name == "Session":
            self._session(signals, now)
            return
        if name in ("MotorCommandFront", "MotorCommandRear") and \
                (self.holder is None or int(signals["SessionId"]) != self.holder):
            # Not the session it serves (none, or another node's): never applied, and
            # no proof of life for the watchdog or for the holder's session either.
            self.link.protocol.rejected["foreign_session"] += 1
            return
        if self.holder is not None:
            self.holder_heard = now
        if name in ("MotorCommandFront", "MotorCommandRear"):
            axle = 0 if name.endswith("Front") else 1
            if not self.driver.command(now):
                return  # a latched stop
            v = float(signals["Voltage"]) if signals["Enable"] else 0.0
            self.volts[axle] = min(self.motor.V_max, max(-self.motor.V_max, v))
        elif name == "Sync":
            if not signals["PeriodUs"]:  # a probe (bring-up): answer, the pendulum still held
                self.send_sensors()
                return
            if self.t_physics0 is None:  # the controller is there: let go of the pendulum
                self.t_physics0 = now
                self.events.append((now, "physics started"))
            self.advance_to(now)
            self.send_sensors()
        elif name == "EmergencyStop":
            self._latch(now, "emergency stop from the controller", int(signals["Reason"]))

    def _session(self, signals: dict, now: float) -> None:
        """A controller opens or closes its session (the DBC's Session)."""
        sid = int(signals["SessionId"])
        if int(signals["Command"]) == CLOSE:
            if sid == self.holder:
                self._release(now, f"session 0x{sid:04X} closed")
            return
        if int(signals["Command"]) != OPEN:
            return
        result = SESSION_RESULT["Accepted"]
        if self.holder is not None and self.holder != sid:
            result = SESSION_RESULT["Busy"]
        elif self.state == ESTOP and self.stop_reason == REASON_OPERATOR:
            result = SESSION_RESULT["OperatorStop"]
        else:
            if signals["ResetPhysics"]:
                self.reset_physics()
            if abs(self.plant.state[2]) > self.track_limit_m:
                result = SESSION_RESULT["OffTrack"]
        if result == SESSION_RESULT["Accepted"]:
            if self.holder != sid:
                self.sessions += 1
                self.events.append((now, f"session 0x{sid:04X} opened"))
            self.holder, self.holder_heard = sid, now
            self.link.protocol.resync()  # the new controller's counters start anywhere
            self.driver.release()
        self.link.send("SessionAck", SessionId=sid, Result=result, State=self.state,
                       Holder=self.holder or 0)

    def _release(self, now: float, why: str) -> None:
        self.holder = self.holder_heard = None
        self.driver.switch_off(now)
        self.volts[:] = 0.0
        self.events.append((now, why))

    def reset_physics(self) -> None:
        """Back to x0, held there until the next Sync (a new session's start)."""
        self.plant.reset()
        self.sensors.reset()
        self.metrics = MetricsAccumulator(self.plant.dt, theta_limit=math.inf)
        self.plant_status = kernels.ST_RUNNING
        self.t_physics0 = None
        self.volts[:] = 0.0

    def tick(self, now: float) -> None:
        """Physics up to ``now``, then the watchdog, the track limit and the
        periodic frames."""
        self.advance_to(now)
        if self.driver.watchdog_expired(now):
            self.driver.trip_watchdog(now)
            self.volts[:] = 0.0
        if self.state != ESTOP and abs(self.plant.state[2]) > self.track_limit_m:
            self._latch(now, "track limit", REASON_TRACK_LIMIT)
            self.link.send("EmergencyStop", Reason=REASON_TRACK_LIMIT, Source=SOURCE_CART)
        if self.holder is not None and now - self.holder_heard > SESSION_TIMEOUT_S:
            self._release(now, f"session 0x{self.holder:04X} timed out (no frame for {SESSION_TIMEOUT_S:g} s)")
        self.send_periodic(now)

    def send_periodic(self, now: float) -> None:
        """MotorStatus and HeartbeatCart when they are due."""
        if now >= self._next_status:
            self._next_status += self.status_period_s
            rejected = sum(self.link.protocol.rejected.values()) % 256
            for i, name in enumerate(("MotorStatusFront", "MotorStatusRear")):
                self.link.send(name, Voltage=float(self.volts[i]), Current=float(self.current[i]),
                               State=self.state, Rejected=rejected)
        if now >= self._next_heartbeat:
            self._next_heartbeat += self.heartbeat_period_s
            self.link.send("HeartbeatCart", State=self.state, UptimeMs=int((now - self.t0) * 1000) % 2**32,
                           SaturatedSamples=min(255, sum(n for key, n in self.link.protocol.saturated.items()
                                                         if key.split(".")[0] in SENSOR_FRAMES)))

    def _latch(self, now: float, why: str, reason: int) -> None:
        """A latched EmergencyStop: motors off until a new session."""
        self.driver.latch(now, why, reason)
        self.volts[:] = 0.0

    def advance_to(self, now: float) -> None:
        """Step the physics (fixed step) until its time reaches ``now``. The
        physics waits for the controller's first Sync (someone holds the
        pendulum at x0 until the controller is there)."""
        if self.t0 is None:
            self.start(now)
        if self.t_physics0 is None:
            return
        target = int((now - self.t_physics0) / self.plant.dt)
        behind = target - self.plant.k
        if behind > int(0.05 / self.plant.dt):  # more than 50 ms behind: skip, count
            self.overruns += 1
            self.t_physics0 += (behind - 1) * self.plant.dt
            target = self.plant.k + 1
        while self.plant.k < target and self.plant_status == kernels.ST_RUNNING:
            self._step()

    def _step(self) -> None:
        p = self.plant
        volts = self.volts if self.state == RUNNING else np.zeros(2)
        if hasattr(p, "set_voltages"):
            p.set_voltages(volts)
            _, status = p.advance(0.0, 1, self.metrics)
            self.current[:] = p._current
        else:
            omega = p.state[3] / self.wheel_radius
            force = 0.0
            for i in range(2):
                tau, self.current[i] = self.motor.wheel_torque(volts[i], omega)
                force += tau / self.wheel_radius
            _, status = p.advance(force, 1, self.metrics)
        self.sensors.record()
        self.plant_status = status

    def send_sensors(self) -> None:
        enc, imu = self.sensors.read()
        self.link.send("EncoderFeedback", Counts=int(enc.counts), TimestampMs=int(enc.t * 1000) % 65536)
        self.link.send("ImuFeedback", GyroRate=imu.gyro, AccelTangential=imu.accel_t, AccelAxial=imu.accel_u)

    # --- real time ---------------------------------------------------------------------
    def run(self, stop: threading.Event, duration: Optional[float] = None) -> None:
        """Serve the bus in real time until ``stop`` is set (or ``duration`` s).
        An exception in a period is a CartFault stop (:meth:`fault`) and the
        cart serves on; one outside them (starting up) stops the cart with
        its motors off, silent, kept in :attr:`crash` and the events."""
        self.crash: Optional[str] = None
        try:
            self._serve(stop, duration)
        except Exception as exc:
            self.volts[:] = 0.0
            self.crash = f"{type(exc).__name__}: {exc}"
            self.events.append((self.link.clock(), f"crashed: {self.crash}"))

    def _serve(self, stop: threading.Event, duration: Optional[float]) -> None:
        clock = self.link.clock
        self.warm_up()
        self.start(clock())
        end = math.inf if duration is None else self.t0 + duration
        while not stop.is_set() and clock() < end:
            base = self.t_physics0 if self.t_physics0 is not None else clock()
            next_step = base + (self.plant.k + 1) * self.plant.dt
            self._handle_each(self.link.receive(max(0.0, min(next_step - clock(), 0.002))))
            try:
                self.tick(clock())
            except Exception as exc:
                self.plant_status = kernels.ST_DIVERGED  # a plant that fails is not stepped again
                self.fault(clock(), exc)
                self.send_periodic(clock())  # the status and the heartbeat go on: the cart is alive
        # Stopped (the run's own cart at the end of a run): what has arrived,
        # such as the controller's last stop and Close, still acts, as on a
        # cart that stays powered; a cart going away takes no new session.
        self._handle_each(self.link.receive(0.0), stopping=True)

    def _handle_each(self, frames, stopping: bool = False) -> None:
        """Each frame in the order it arrived, with its own signals. Nothing a
        frame carries takes the cart down: it stops, safely, and goes on
        answering (each frame on its own). ``stopping``: a Session Open is
        not answered."""
        for name, signals, now in frames:
            if stopping and name == "Session" and int(signals["Command"]) == OPEN:
                continue
            try:
                self.handle(name, signals, now)
            except Exception as exc:
                self.fault(self.link.clock(), exc)

    def fault(self, now: float, exc: Exception) -> None:
        """An exception in a period: motors off and a latched EmergencyStop
        (reason CartFault), said once on the bus; the next session releases it.
        :attr:`faults` keeps each latch's first exception; :attr:`fault_count` counts all."""
        self.fault_count += 1
        if self.state == ESTOP and self.stop_reason == REASON_CART_FAULT:
            return
        self.faults.append(f"{type(exc).__name__}: {exc}")
        self._latch(now, f"cart fault: {self.faults[-1]}", REASON_CART_FAULT)
        try:
            self.link.send("EmergencyStop", Reason=REASON_CART_FAULT, Source=SOURCE_CART)
        except Exception:  # (a bus that fails too: the motors are off all the same)
            pass

    def start_thread(self) -> tuple[threading.Thread, threading.Event]:
        """Run in a daemon thread (``hal.virtual_cart_process=false``); returns (thread, stop)."""
        stop = threading.Event()
        thread = threading.Thread(target=self.run, args=(stop,), name="virtual-cart", daemon=True)
        thread.start()
        return thread, stop


if __name__ == "__main__":
    # ``python -m cpsmc.hal.can.virtual_cart`` runs the virtual cart's program, the one
    # installed beside the CAN database (hil/virtual_cart.py in a checkout):
    # this module is the cart itself, the program adds the command line.
    import runpy

    from cpsmc.common.resources import hil_dir

    runpy.run_path(str(hil_dir() / "virtual_cart.py"), run_name="__main__")

