"""The analytic plant: :mod:`cpsmc.core.model` integrated with fixed-step RK4.

========  ===================================================  ======
item      meaning                                              unit
========  ===================================================  ======
state     [θ, θ̇, y, ẏ], convention ``paper`` or ``upright``     rad, rad/s, m, m/s
input     u, horizontal force on the cart (held per step)      N
dt        integration step (1e-4 s or finer for Table 1)       s
events    mass change and force pulse from the scenario,       —
          on the plant only (the controller keeps its copy)
========  ===================================================  ======
"""

from __future__ import annotations

import dataclasses


import numpy as np

from cpsmc.common.checks import positive
from cpsmc.common.schema import schema_from
from cpsmc.core.metrics import MetricsAccumulator
from cpsmc.core.model import CartPoleModel, CartPoleParams
from cpsmc.core.scenarios import Scenario, schedule
from cpsmc.numerics import kernels
from cpsmc.plants.base import Plant

PlantConfig = schema_from(
    CartPoleParams, "PlantConfig",
    """Analytic plant: the fields of cpsmc.core.model.CartPoleParams (m, M kg, l m,
    g m/s², b_cart N·s/m, b_pivot N·m·s/rad), dt: RK4 step (s); model: paper | upright.""",
    __name__,
    extra=[("backend", str, dataclasses.field(default="ode")),
           ("model", str, dataclasses.field(default="paper")),
           ("dt", float, dataclasses.field(default=1e-4))])


class AnalyticPlant(Plant):
    """RK4 integration of the model, with the scenario's events."""

    name = "ode"
    Config = PlantConfig

    @classmethod
    def from_config(cls, pcfg, design: CartPoleModel, scenario: Scenario, x0) -> "AnalyticPlant":
        """The true plant: the design model's parameters (the scenario changes the plant's)."""
        return cls(design, pcfg.dt, x0=x0, scenario=scenario)

    def __init__(self, model: CartPoleModel, dt: float, x0=(0.1, 0.0, 0.0, 0.0),
                 scenario: Scenario | None = None):
        positive("dt", dt)
        self.model = model
        self.dt = float(dt)
        self.scenario = scenario or Scenario()
        self.events = schedule(self.scenario, model.params, self.dt)
        self.sched_k = self.events.k
        self.sched_P = self.events.packed(model.convention)
        self.sched_f = self.events.force
        self.x0 = np.asarray(x0, dtype=np.float64).copy()
        if self.x0.shape != (4,) or not np.all(np.isfinite(self.x0)):
            raise ValueError(f"x0: need four finite numbers [theta, dtheta, y, dy], got {x0!r}")
        self.reset()

    def reset(self) -> None:
        self.x = self.x0.copy()
        self.k = 0
        self._u = 0.0  # the last force command (N), for accelerations()

    @property
    def state(self) -> np.ndarray:
        return self.x.copy()

    def disturbance_at(self, k: int) -> float:
        return self.events.force_at(k)

    def event_args(self) -> tuple:
        """(sched_k, sched_P, sched_f): the scenario's schedule for the kernels."""
        return self.sched_k, self.sched_P, self.sched_f

    def accelerations(self) -> tuple[float, float]:
        j = self.events.segment(self.k)
        d = np.empty(4)
        kernels.cartpole_derivs(self.x, self._u + self.sched_f[j], self.sched_P[j], d)
        return float(d[1]), float(d[3])

    def wheel_angle(self, radius: float) -> float:
        return float(self.x[2]) / radius

    def advance(self, u: float, n: int, metrics: MetricsAccumulator) -> tuple[int, int]:
        self._u = float(u)
        taken, status, _ = kernels.plant_advance(
            self.x, self.k, n, self.dt, *self.event_args(), float(u), metrics.acc,
            metrics.settle_band, metrics.theta_limit, metrics.y_limit)
        self.k += taken
        return taken, status
