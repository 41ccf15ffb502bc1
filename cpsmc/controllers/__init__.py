"""Controllers: the registry, and cpsmc's own laws.

================  =============================================  ==================
name              law                                            module
================  =============================================  ==================
``fosmc``         first-order sliding mode (32)                  :mod:`.fosmc`
``sta``           super-twisting (33)                            :mod:`.sta`
``asta``          adaptive super-twisting (15)-(17)              :mod:`.asta`
``lqr``           discrete LQR baseline (state feedback)         :mod:`.lqr`
``fosmc_bl``      FOSMC with a boundary layer                    :mod:`.boundary_layer`
``twisting``      Levant's twisting algorithm (2-sliding)        :mod:`.twisting`
================  =============================================  ==================

The last two come in exactly as a plug-in's do: through entry points in
cpsmc's own ``pyproject.toml``. Every one, cpsmc's own and a plug-in's, is a class that follows the contract
of :mod:`cpsmc.controllers.base`, registered under the entry-point group
``cpsmc.controllers`` or with :func:`register_controller`. Nothing else in
cpsmc lists controller names: configs, checks, reports and Monte Carlo read
:data:`CONTROLLERS`.
"""

from __future__ import annotations

import inspect

from cpsmc.common.registry import Registry
from cpsmc.controllers.base import Controller, SlidingModeController, gain_fields


def validate_contract(cls) -> None:
    """Refuse a class that does not follow the controller contract, in one line."""
    what = getattr(cls, "__qualname__", repr(cls))
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise TypeError(f"{what}: a controller subclasses cpsmc.Controller or cpsmc.SlidingModeController")
    for name, _, _ in cls.fields():  # Gains: a dataclass or NamedTuple whose fields have defaults
        if name == "defaults" or name.startswith("_"):
            raise TypeError(f"{what}.Gains.{name}: a gain may not be named like a Hydra key "
                            "(defaults, or a name starting with _)")
    law = inspect.getattr_static(cls, "law")
    if law is inspect.getattr_static(Controller, "law") or law is inspect.getattr_static(SlidingModeController, "law"):
        raise TypeError(f"{what}: defines no law")
    fn = law.__func__ if isinstance(law, staticmethod) else law
    fn = getattr(fn, "py_func", fn)
    try:
        n_args = len(inspect.signature(fn).parameters)
    except (TypeError, ValueError):
        n_args = 4
    if n_args != 4:
        arg = "sigma" if cls.sliding else "x"
        raise TypeError(f"{what}.law: must be law(gains, state, {arg}, Ts), a static function of 4 arguments")
    state = cls.first_state(cls.Gains())
    names = tuple(cls.state_names)
    if names and len(names) != len(state):
        raise TypeError(f"{what}.state_names: {len(names)} names for {len(state)} state entries")


#: name → controller class (cpsmc's own, then entry points, then register_controller).
CONTROLLERS = Registry("controller", "cpsmc.controllers", key=lambda cls: cls.name or cls.__name__.lower(),
                       validate=validate_contract, config_group="controller")


def register_controller(cls, name: str | None = None):
    """Register a controller class (also usable as a decorator); returns it.

        >>> import dataclasses, cpsmc
        >>> @dataclasses.dataclass
        ... class Gains:
        ...     h: float = 1.0
        >>> class Relay(cpsmc.SlidingModeController):
        ...     Gains = Gains
        ...     @staticmethod
        ...     def law(gains, state, sigma, Ts):
        ...         return -gains.h if sigma > 0 else gains.h
        >>> cpsmc.register_controller(Relay).name
        'relay'
    """
    CONTROLLERS.register(cls, name)  # its Hydra schema is stored at the next composition
    return cls


def controller_class(name: str):
    """The registered class called ``name`` (ValueError naming the options)."""
    return CONTROLLERS.get(name)


from cpsmc.controllers.asta import ASTA  # noqa: E402
from cpsmc.controllers.fosmc import FOSMC  # noqa: E402
from cpsmc.controllers.lqr import LQR, lqr_gain  # noqa: E402
from cpsmc.controllers.sta import STA  # noqa: E402

for _cls in (FOSMC, STA, ASTA, LQR):
    CONTROLLERS.register(_cls, builtin=True)


__all__ = ["ASTA", "CONTROLLERS", "Controller", "FOSMC", "LQR", "STA", "SlidingModeController",
           "controller_class", "gain_fields", "lqr_gain", "register_controller", "validate_contract"]
