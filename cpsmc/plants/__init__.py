"""Plants: the true systems a run controls.

``ode``: :class:`cpsmc.plants.ode.AnalyticPlant`, the analytic model of
:mod:`cpsmc.model` integrated with fixed-step RK4.
"""

from cpsmc.plants.base import Plant
from cpsmc.plants.ode import AnalyticPlant

__all__ = ["AnalyticPlant", "Plant"]
