"""The plant interface the control loop relies on."""

from __future__ import annotations

import abc

import numpy as np

from cpsmc.core.metrics import MetricsAccumulator


class Plant(abc.ABC):
    """A true system stepped with a fixed integration step ``dt`` (s).

    It exposes its true state (θ, θ̇, y, ẏ) for logging and metrics and takes
    parameter changes and external forces from the scenario at step indices.
    """

    dt: float
    k: int  # integration steps taken since reset
    #: Plant-specific log columns after the ``kernels.L_*`` ones, written by
    #: :meth:`write_log_extra` and recorded on ``log_topic``: (name, description).
    log_topic: str | None = None
    log_title: str | None = None
    log_fields: tuple[tuple[str, str], ...] = ()

    @abc.abstractmethod
    def accelerations(self) -> tuple[float, float]:
        """(θ̈ rad/s², ÿ m/s²) over the last step, for the IMU model."""

    @abc.abstractmethod
    def wheel_angle(self, radius: float) -> float:
        """Angle (rad) of the wheel the encoder sits on, positive rolling
        towards +y; ``radius`` is that of a virtual wheel on a plant without one."""

    def actuate(self, u: float) -> None:
        """Latch the command ``u`` (N) at the start of a control period, before
        it is logged (a drivetrain turns it into motor commands here). Nothing
        by default; :meth:`advance` latches it too if this was not called."""

    def write_log_extra(self, row: np.ndarray) -> None:
        """Fill the ``log_fields`` columns of one log row (nothing by default)."""

    @property
    def t(self) -> float:
        """Simulated time (s)."""
        return self.k * self.dt

    @property
    @abc.abstractmethod
    def state(self) -> np.ndarray:
        """True state [θ, θ̇, y, ẏ] (a copy)."""

    @abc.abstractmethod
    def disturbance_at(self, k: int) -> float:
        """External force on the cart at step k (N)."""

    @abc.abstractmethod
    def advance(self, u: float, n: int, metrics: MetricsAccumulator) -> tuple[int, int]:
        """Hold the cart force command ``u`` (N) for ``n`` steps, integrating
        the metrics at every step. Returns (steps taken, status code); stops
        early on a terminal status (``kernels.ST_*``)."""
