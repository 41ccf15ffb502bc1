"""The controller base class: shared state handling, one kernel hook."""

from __future__ import annotations

import math

import numpy as np

from cpsmc import kernels
from cpsmc.surface import SlidingSurface


class Controller:
    """A sampled state-feedback controller on a sliding surface.

    Subclasses set :attr:`law` (a ``kernels.LAW_*`` code), the gains array
    and the initial controller state; :meth:`update` does the rest.

    Ts: control period (s); u_limit: actuator force limit (N), symmetric.
    After each update, :attr:`diag` holds [u, u_eq, u_sw, σ, α, β].
    """

    name = "controller"
    law = -1

    def __init__(self, surface: SlidingSurface, Ts: float, gains, initial_state=(0.0, 0.0),
                 u_limit: float = math.inf):
        if not (Ts > 0 and math.isfinite(Ts)):
            raise ValueError(f"Ts: must be a finite number > 0, got {Ts!r}")
        if not u_limit > 0:
            raise ValueError(f"u_limit: must be > 0, got {u_limit!r}")
        self.surface = surface
        self.Ts = float(Ts)
        self.u_limit = float(u_limit)
        self.gains = np.asarray(gains, dtype=np.float64)
        self._initial_state = np.asarray(initial_state, dtype=np.float64)
        self.state = self._initial_state.copy()
        self.diag = np.zeros(kernels.N_DIAG)

    def reset(self) -> None:
        """Back to the initial controller state (u2, α)."""
        self.state[:] = self._initial_state
        self.diag[:] = 0.0

    def update(self, x: np.ndarray) -> float:
        """One control period from state estimate ``x``: the force u (N), unsaturated.
        Saturation and bookkeeping are the loop's job (:func:`kernels.saturate_and_record`)."""
        return kernels.control_step(self.law, self.gains, self.state, self.surface.S,
                                    self.surface.Keq, self.surface.inv_b,
                                    np.asarray(x, dtype=np.float64), self.Ts, self.diag)

    @property
    def alpha(self) -> float:
        return float(self.state[1])

    def describe(self) -> dict:
        """Name, gains and surface, for logs and reports."""
        return {"name": self.name, "gains": self.gains.tolist(), "c": list(self.surface.c),
                "Ts": self.Ts}
