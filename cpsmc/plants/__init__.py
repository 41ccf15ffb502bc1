"""Plants: the true systems a run controls, by backend name.

==========  ===================================================  ===================
backend     plant                                                module
==========  ===================================================  ===================
``ode``     the analytic model of :mod:`cpsmc.core.model`, RK4   :mod:`.ode`
``pymunk``  the rigid-body cart: chassis, axles, DC motors       :mod:`.rigid`
==========  ===================================================  ===================

A plant class has ``name``, ``Config`` (its Hydra schema, ``plant=<name>``),
``from_config(plant_config, design_model, scenario, x0)`` and optionally
``design_params(plant_config, params)`` (what the controller's design model
sees); ``plant_config`` is the run's typed ``config.plant``, an instance of
``Config``. Third-party plants register under the entry-point group ``cpsmc.plants``.
"""

from cpsmc.common.registry import Registry
from cpsmc.plants.base import Plant
from cpsmc.plants.ode import AnalyticPlant

#: backend name → plant class.
PLANTS = Registry("plant", "cpsmc.plants", key=lambda cls: cls.name, config_group="plant")
PLANTS.register(AnalyticPlant, builtin=True)
# pymunk is imported when a run asks for the rigid-body cart, not by every user of ode.
PLANTS.register_lazy("pymunk", "cpsmc.plants.rigid:RigidBodyCart", builtin=True)

__all__ = ["AnalyticPlant", "PLANTS", "Plant"]
