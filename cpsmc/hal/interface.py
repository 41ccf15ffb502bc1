"""The cart interface the control loop talks to, with a lifecycle (as
ros2_control's hardware interface): a backend is a cart, simulated or real,
seen through its motor driver, encoder and IMU.

===============  ================================================================
call             what it does
===============  ================================================================
``configure()``  open what the cart needs (a bus, a plant), touching no actuator
``activate()``   take the cart for one session (the bring-up handshake on CAN);
                 returns None, or why the cart is not there
``read(t)``      once per period, at its start ``t`` (s, on the loop's clock):
                 ask the cart for its sensors and return the period's
                 :class:`SensorFrame`
``write(c, t)``  once per period: the actuator command ``c`` (a NumPy array in
                 the units of :attr:`CartInterface.drivetrain`)
``estop(why)``   motors to zero at once and latch the cart's stop (a
                 :class:`StopReason`)
``idle(t)``      nothing is sent until ``t``: the cart runs on its own (a
                 simulated cart advances its physics; a real one just runs)
``deactivate()`` motors to zero, release the cart (end of the session; not
                 called after the controller died: it sends nothing more)
===============  ================================================================

A backend is made of the HAL's devices (:mod:`cpsmc.hal.base`): its
``motor`` (a :class:`~cpsmc.hal.base.Motor`), ``encoder`` and ``imu``.

The loop (:mod:`cpsmc.engine.control_loop`) knows nothing of how a backend reaches
its cart: it reads one frame and writes one command per period. A backend
that knows the true state (a simulation) reports it in the frame and scores
it in :attr:`CartInterface.true_metrics` at every physics step; the loop
then scores only the commands there. Otherwise the loop scores its estimate.
"""

from __future__ import annotations

import abc
import contextlib
import dataclasses
import enum
import math
from typing import Optional

import numpy as np

from cpsmc.hal.base import Clock
from cpsmc.hal.sensors import EncoderReading, ImuReading
from cpsmc.numerics import kernels


class CartState(enum.IntEnum):
    """The motor driver's state, as every cart reports it. Named and numbered
    as the CAN protocol's value table (hil/cart.dbc, ``HeartbeatCart.State``;
    a test holds them equal)."""

    Off = 0            # no session, motors off
    Running = 1        # in a session, taking motor commands
    Watchdog = 2       # no valid motor command within the watchdog time: motors off until the next one
    EmergencyStop = 3  # an emergency stop: motors off, latched until the next session


class StopReason(enum.IntEnum):
    """Why a cart was stopped (``CartInterface.estop``), as the CAN protocol's
    ``EmergencyStop.Reason`` numbers it."""

    TrackLimit = 1       # the cart reached the end of its track
    Watchdog = 2         # the motor driver's watchdog fired
    Operator = 3         # a person pressed stop
    ControllerAbort = 4  # the controller aborted the run (its own error, a fault it detected)
    StaleSensors = 5     # the sensors' data was too old to control with
    AngleLimit = 6       # the pendulum left the angle the run allows
    CartFault = 7        # the cart's own software failed in a period (it stops, and keeps serving)


class StopSource(enum.IntEnum):
    """Who sent an emergency stop (``EmergencyStop.Source``)."""

    Cart = 1
    Controller = 2


class ControllerDied(Exception):
    """The controller is gone (an injected fault): the loop ends at once and
    sends nothing more, not even a stop. Only the cart's watchdog acts."""


@dataclasses.dataclass
class SensorFrame:
    """What one period's :meth:`CartInterface.read` returns.

    ==================  =========================================================
    field               meaning
    ==================  =========================================================
    t                   the period start the frame answers (s, loop clock)
    fresh               True when the sensors answered *this* period's request;
                        False: the readings are the previous ones (lost, late
                        or silent sensors)
    encoder, imu        the newest readings (None before the first one, and
                        with ideal sensors)
    state               an ideal full-state sensor's reading [θ, θ̇, y, ẏ]
                        (rad, rad/s, m, m/s), else None: the loop's
                        estimator makes the state from encoder and IMU
    sensor_rx           when the newest readings arrived (s, loop clock)
    motor_status_rx     when the motor driver last reported (s), None if never
    motor_state         its state (:class:`CartState`), None if never
    cart_stop           the cart stopped itself (emergency stop frame): why
    takeover            another node took or closed this controller's session
                        of the cart (a Session frame it did not send, a
                        SessionAck for another holder): what it saw
    truth, truth_t      the true state and its time (s): simulation only
    f_ext               external force on the cart at truth_t (N)
    status              the true plant's status (``kernels.ST_*``)
    ==================  =========================================================
    """

    t: float = 0.0
    fresh: bool = False
    encoder: Optional[EncoderReading] = None
    imu: Optional[ImuReading] = None
    state: Optional[np.ndarray] = None
    sensor_rx: float = -math.inf
    motor_status_rx: Optional[float] = None
    motor_state: Optional[int] = None
    cart_stop: Optional[str] = None
    takeover: Optional[str] = None
    truth: Optional[np.ndarray] = None
    truth_t: float = 0.0
    f_ext: float = 0.0
    status: int = kernels.ST_RUNNING


class ForceDrive:
    """The drivetrain of a force-driven plant (the paper's input): the command
    is the cart force itself, one value (N)."""

    unit = "N"
    n_axles = 1
    saturated = np.zeros(1, dtype=bool)

    def command(self, force: float, frame: SensorFrame, x_hat: np.ndarray) -> np.ndarray:
        return np.array([force])


class MotorDrive:
    """The drivetrain of a motor-driven cart: the cart force → one voltage per
    axle at the estimated wheel speed (:class:`cpsmc.core.drivetrain.Drivetrain`)."""

    unit = "V"

    def __init__(self, drivetrain):
        self.drivetrain = drivetrain
        self.n_axles = drivetrain.n_axles

    @property
    def saturated(self) -> np.ndarray:
        return self.drivetrain.saturated

    def command(self, force: float, frame: SensorFrame, x_hat: np.ndarray) -> np.ndarray:
        omega = x_hat[3] / self.drivetrain.wheel_radius
        return self.drivetrain.voltages(force, np.full(self.drivetrain.n_axles, omega))


class CartInterface(abc.ABC):
    """A cart with a lifecycle. Subclasses implement the five calls; the
    public attributes say what the loop may rely on."""

    #: How the loop turns its force into this cart's command (ForceDrive, MotorDrive).
    drivetrain = ForceDrive()
    #: A simulation scores the true state here at every physics step (else None).
    true_metrics = None
    #: How long the cart's own watchdog takes to stop the motors without commands (s):
    #: after a dead controller the loop lets the cart run four times that long.
    watchdog_s: float = 0.05
    #: Extra log sources (objects with log_topic, log_title, log_fields,
    #: write_log_extra), e.g. a simulated plant's drivetrain columns.
    log_sources: tuple = ()
    #: Extra facts for the ``loop`` object of metrics.json (a dict; a property may compute it).
    report: dict = {}
    #: True for a cart the engines advance in lock-step with a plant of this process
    #: (``hal=sim``: the fused engine may stand in for the loop); else the session runner
    #: (:func:`cpsmc.engine.session.run_session`) drives it on the wall clock.
    lockstep: bool = False
    #: True when the cart's frames carry the whole state (no estimator needed).
    full_state: bool = False
    #: True when the cart's frames go to the run's log (``/can/frames``).
    logs_frames: bool = False
    #: True when the cart is reached over a link of frames, where the frame-level
    #: faults (drop, duplicate, reorder, corrupt: ``FaultSpec.CAN_ONLY``) apply.
    link_faults: bool = False
    #: True to spin through each period instead of sleeping.
    busy_wait: bool = False
    #: Background work for each period's idle end, ``f(deadline)`` (or None).
    idle_work = None

    @classmethod
    def check_config(cls, config, Ts: float) -> None:
        """Refuse what this backend cannot run, before anything runs: raise
        :class:`cpsmc.common.errors.ConfigError` with one line naming the key
        (``config``: the run's typed config, :class:`cpsmc.config.compose.Config`,
        its ``hal`` an instance of this class's ``Config``; ``Ts``: its control
        period, s). The schema has checked types already; by default nothing more."""

    # --- the session (cpsmc.engine.session.run_session) ---------------------------------
    @classmethod
    @contextlib.contextmanager
    def session(cls, exp, frame_log=None, stop=None):
        """The cart of one run, open for its session: by default
        ``cls.from_config(exp.config.hal, exp)`` (``exp.config.hal``: an
        instance of this class's ``Config``). A backend whose session opens
        something (a bus, a device) overrides this and closes it after the run.
        ``frame_log``: the recorder's frame log, for a cart that
        :attr:`logs_frames`; ``stop()``: True when the run is asked to end."""
        yield cls.from_config(exp.config.hal, exp)

    @classmethod
    def attachments(cls, config) -> dict:
        """Files the run's log carries (name → bytes), e.g. a CAN database
        (``config``: the run's typed config)."""
        return {}

    def loop_clock(self) -> Clock:
        """The clock of the session's loop."""
        return Clock()

    def segment_written(self) -> None:
        """A segment of log rows went to the recorder."""

    def finish(self) -> None:
        """The loop ended; the session is still open."""

    def fault_evidence(self) -> tuple:
        """What an injected fault's outcome reads: (the cart's own stops as
        (clock time s, what), the link's fault counts, extra facts)."""
        return getattr(self, "events", ()), {}, {}

    def session_metrics(self) -> dict:
        """Extra keys of metrics.json."""
        return {"metrics_source": f"estimate (the controller's view of {getattr(self, 'name', type(self).__name__)})"}

    def configure(self) -> None:
        """Open what the cart needs; nothing moves."""

    @abc.abstractmethod
    def activate(self, t: float) -> Optional[str]:
        """Take the cart for a session at clock time ``t``; None or why not."""

    @abc.abstractmethod
    def read(self, t: float) -> SensorFrame:
        """The sensor frame of the period starting at ``t``."""

    @abc.abstractmethod
    def write(self, command: np.ndarray, t: float) -> None:
        """The period's actuator command (units of :attr:`drivetrain`)."""

    @abc.abstractmethod
    def estop(self, reason: int, t: float) -> None:
        """Motors to zero, and latch the cart's emergency stop."""

    def stop_motors(self, t: float) -> None:
        """Motors to zero (no latch): every way out of the loop does this."""
        self.write(np.zeros(self.drivetrain.n_axles), t)

    def idle(self, t: float) -> None:
        """Let the cart run without commands until ``t`` (nothing by default)."""

    def silent(self, t: float) -> Optional[str]:
        """Asked when the loop gives up on the cart's data at ``t``: why the
        cart itself seems gone (no sign of life of its own), or None when it
        is alive or cannot tell (the loop's reason stands)."""
        return None

    def deactivate(self, t: float) -> None:
        """Motors to zero and release the cart."""
        self.stop_motors(t)

    def arm(self, t0: float) -> None:
        """The loop's clock started at ``t0`` (fault injection counts from it)."""
