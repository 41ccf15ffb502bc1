"""``hal=sim``: a simulated cart behind the cart interface, in simulated time
(or in real time with ``hal.clock=wall``).

The cart is a plant (analytic or rigid body) and the HAL's devices around
it: :class:`SimMotor` (the cart force, N: the rigid-body plant turns it into
wheel voltages itself, at the wheel speeds of that instant), and with
``hal.sensors=realistic`` :class:`SimEncoder` and :class:`SimImu` fed by
:class:`cpsmc.hal.sensors.SimSensors`. With ``ideal`` sensors the frame
carries the true state (a full-state sensor: the paper's setting).

What a motor driver does, the simulated one does too: a command is held
until the next one; no command for ``watchdog_s`` → force off (state
Watchdog) until a command comes; an emergency stop latches (force off
until the next session). ``latency_periods`` delays every command by that
many control periods (transport latency). ``lag_s`` > 0 makes the force a
first-order lag of the command (a motor's electrical and mechanical time
constant): τ·Ḟ = u − F, integrated exactly over each physics step (the
plant sees the step's mean force; dt ≪ τ). :meth:`SimCart.read` advances the
physics to the period's start, one physics step at a time when the sensors
need the history, and scores the true state at every step.
"""

from __future__ import annotations

import collections
import math
from typing import Optional

import numpy as np

from cpsmc.core.metrics import MetricsAccumulator
from cpsmc.hal.base import Encoder, Imu, Motor
from cpsmc.hal.driver import RUNNING, MotorDriver
from cpsmc.hal.interface import CartInterface, SensorFrame
from cpsmc.hal.sensors import SimSensors
from cpsmc.numerics import kernels


class SimMotor(Motor):
    """The simulated plant's actuator: the cart force (N), no clamp (the
    controller saturates its own command)."""

    zero_non_finite = False

    def __init__(self, cart: "SimCart"):
        super().__init__("sim_motor", 1, math.inf)
        self.cart = cart

    def _write(self, force: np.ndarray) -> None:
        self.cart._command(float(force[0]), self.t_command)


class _Sampled:
    """A simulated sensor device: :meth:`SimCart.read` samples the plant's
    sensors and hands the reading over in ``pending``; ``read`` returns it."""

    def __init__(self, name: str):
        super().__init__(name)
        self.pending = None

    def _read(self):
        reading, self.pending = self.pending, None
        return reading


class SimEncoder(_Sampled, Encoder):
    def __init__(self):
        super().__init__("sim_encoder")


class SimImu(_Sampled, Imu):
    def __init__(self):
        super().__init__("sim_imu")


class SimCart(CartInterface):
    """A plant as a cart (see the module doc); ``hal=sim``, built by
    :func:`cpsmc.config.build.build_sim_cart`. ``sensors``: SimSensors for
    realistic readings, None for ideal ones (the true state). ``watchdog_s``
    None: five control periods, at least 50 ms (a driver's watchdog must
    outlast a period, or a slow controller would trip it every period)."""

    name = "sim"
    lockstep = True  # advanced with this process's plant: the engines run it (cpsmc.engine.closed_loop)

    def __init__(self, plant, settings, sensors: Optional[SimSensors] = None,
                 watchdog_s: Optional[float] = None, latency_periods: int = 0, lag_s: float = 0.0):
        self.plant, self.settings, self.sensors = plant, settings, sensors
        if not (int(latency_periods) == latency_periods and latency_periods >= 0):
            raise ValueError(f"latency_periods: must be an integer >= 0, got {latency_periods!r}")
        if not (math.isfinite(lag_s) and lag_s >= 0):
            raise ValueError(f"lag_s: must be a finite number >= 0 (s), got {lag_s!r}")
        self.lag_s = float(lag_s)
        self.lag_decay = math.exp(-plant.dt / self.lag_s) if self.lag_s > 0 else 0.0  # per physics step
        self.watchdog_s = max(0.05, 5 * settings.Ts) if watchdog_s is None else watchdog_s
        self.latency_periods = int(latency_periods)
        self.motor = SimMotor(self)
        self.encoder = SimEncoder() if sensors is not None else None
        self.imu = SimImu() if sensors is not None else None
        self.log_sources = (plant,) if plant.log_fields else ()
        self.frame = SensorFrame()
        self.driver = MotorDriver(self.watchdog_s)
        self.true_metrics: Optional[MetricsAccumulator] = None

    # --- lifecycle ------------------------------------------------------------------
    def activate(self, t: float) -> Optional[str]:
        s = self.settings
        self.true_metrics = MetricsAccumulator(s.dt, s.settle_band, s.theta_limit, s.y_limit)
        self.t_origin, self.k_origin = t, self.plant.k
        self.driver = MotorDriver(self.watchdog_s, state=RUNNING)  # the simulated driver starts powered
        self.force = 0.0                # the force the driver is commanded (N)
        self.lagged = 0.0               # with lag_s: the force the actuator exerts (N)
        self.k_watchdog: Optional[int] = None      # step at which the watchdog trips
        self.pending: collections.deque = collections.deque()  # (step it applies at, force)
        self.status = kernels.ST_RUNNING
        self.frame = SensorFrame()
        return None

    def step_at(self, t: float) -> int:
        """The physics step of clock time ``t``."""
        return self.k_origin + int(round((t - self.t_origin) / self.plant.dt))

    def read(self, t: float) -> SensorFrame:
        self._advance_to(self.step_at(t))
        p, f = self.plant, self.frame
        f.t, f.truth, f.truth_t, f.status = t, p.state, p.t, self.status
        f.f_ext = p.disturbance_at(p.k)
        if self.status != kernels.ST_RUNNING:
            return f
        if self.sensors is None:
            f.state = f.truth
        else:
            self.encoder.pending, self.imu.pending = self.sensors.read()
            f.encoder, f.imu = self.encoder.read(t), self.imu.read(t)
        f.fresh, f.sensor_rx = True, t
        f.motor_status_rx, f.motor_state = t, self.state
        return f

    def write(self, command: np.ndarray, t: float) -> None:
        self.motor.command(command, t)

    def _command(self, force: float, t: float) -> None:
        """A command reaches the driver at ``t`` (after the transport latency)."""
        k = self.step_at(t) + self.latency_periods * self.settings.n_sub
        self.pending.append((k, force))
        if k <= self.plant.k:
            self._apply_due()

    @property
    def state(self) -> int:
        """The motor driver's state (a :class:`cpsmc.hal.interface.CartState` code)."""
        return self.driver.state

    @property
    def events(self) -> list[tuple[float, str]]:
        """(clock time s, what) of each change of the motor driver's state."""
        return self.driver.events

    def estop(self, reason: int, t: float) -> None:
        self._advance_to(self.step_at(t))
        self.pending.clear()
        self.driver.latch(self.clock_time(), "emergency stop from the controller", reason)
        self._motors_off()

    def idle(self, t: float) -> None:
        self._advance_to(self.step_at(t))

    def deactivate(self, t: float) -> None:
        self.pending.clear()
        self.driver.switch_off(self.clock_time(), "session ended")
        self._motors_off()

    @property
    def report(self) -> dict:
        return {"state": int(self.state), "events": [e[1] for e in self.events],
                "true_state_end": [float(v) for v in self.plant.state]}

    # --- the motor driver -----------------------------------------------------------
    def clock_time(self) -> float:
        """The physics' present time on the loop's clock (s)."""
        return self.t_origin + (self.plant.k - self.k_origin) * self.plant.dt

    def _motors_off(self) -> None:
        """No force, and no watchdog to trip, unless the driver runs."""
        if not self.driver.running:
            self.force = 0.0
            self.k_watchdog = None

    def _apply_due(self) -> None:
        """Apply every command due at the present step."""
        p = self.plant
        while self.pending and self.pending[0][0] <= p.k:
            _, force = self.pending.popleft()
            if not self.driver.command(self.clock_time()):
                continue  # a latched stop
            self.force = force
            self.k_watchdog = p.k + int(round(self.watchdog_s / p.dt))
            p.actuate(force)

    def _advance_to(self, target: int) -> None:
        """Physics up to step ``target``, holding the force between the steps
        at which a command arrives or the watchdog trips."""
        p = self.plant
        metrics = self.true_metrics
        while p.k < target and self.status == kernels.ST_RUNNING:
            self._apply_due()
            end = target
            if self.pending:
                end = min(end, self.pending[0][0])
            if self.k_watchdog is not None:
                end = min(end, self.k_watchdog)
            if end <= p.k:  # the watchdog trips now
                self.driver.trip_watchdog(self.clock_time())
                self._motors_off()
                continue
            if self.sensors is None and self.lag_s == 0.0:
                _, self.status = p.advance(self.force, end - p.k, metrics)
            else:
                while p.k < end:
                    _, self.status = p.advance(self._step_force(), 1, metrics)
                    if self.sensors is not None:
                        self.sensors.record()
                    if self.status != kernels.ST_RUNNING:
                        break
        self._apply_due()

    def _step_force(self) -> float:
        """The force of the next physics step (N): the held command, or with
        ``lag_s`` the step's mean of the lag's exact response to it (the lag
        state moves to the step's end)."""
        if self.lag_s == 0.0:
            return self.force
        mean, self.lagged = kernels.lag_step(self.force, self.lagged, self.lag_s, self.plant.dt, self.lag_decay)
        return mean
