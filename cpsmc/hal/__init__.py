"""Cart backends (``hal=<name>``): what the one control loop drives.

==========  =============================================  ==========================
name        cart                                           class
==========  =============================================  ==========================
``sim``     a plant, its simulated sensors and motor       :class:`cpsmc.hal.sim.SimCart`
            driver (simulated time, or ``hal.clock=wall``)
``can``     a cart over CAN, frames of ``hil/cart.dbc``    :class:`cpsmc.hal.can.backend.CanBackend`
==========  =============================================  ==========================

A backend class implements :class:`cpsmc.hal.interface.CartInterface` and has
``name``, ``Config`` (its Hydra schema, ``hal=<name>``: a subclass of
:class:`cpsmc.config.compose.CartConfig`), ``from_config(hal_config, experiment)`` (the
cart of one run, from ``hal_config``, an instance of ``Config``) and ``full_state`` (True when its frames carry the whole
state; else the loop's estimator makes it from encoder and IMU). Third-party
backends register under the entry-point group ``cpsmc.carts`` or with
:func:`register_cart`; they run on the wall clock (docs/backend.md).
"""

from cpsmc.common.registry import Registry

#: backend name → cart class. cpsmc's own (sim, can) come from its entry points exactly as a plug-in's do, and
#: each is imported when a run asks for it: python-can is not every user's import.
def _check_cart(cls) -> None:
    """A cart backend is a CartInterface: the loop and the session runner rely on its hooks."""
    from cpsmc.hal.interface import CartInterface

    if not (isinstance(cls, type) and issubclass(cls, CartInterface)):
        raise TypeError(f"{getattr(cls, '__qualname__', cls)}: a cart backend subclasses "
                        "cpsmc.hal.interface.CartInterface (docs/backend.md)")


CARTS = Registry("cart backend", "cpsmc.carts", key=lambda cls: cls.name, validate=_check_cart,
                 config_group="hal", lazy=True)


def register_cart(cls, name: str | None = None):
    """Register a cart backend class (also usable as a decorator); returns it.
    ``hal=<name>`` works at once."""
    for attr in ("Config", "from_config"):
        if not hasattr(cls, attr):
            raise TypeError(f"{cls.__qualname__}: a cart backend needs {attr} (docs/backend.md)")
    CARTS.register(cls, name)  # its Hydra schema is stored at the next composition
    return cls


__all__ = ["CARTS", "register_cart"]


def runs_on_wall_clock(name: str, clock=None) -> bool:
    """Whether a run on cart backend ``name`` (``hal=<name>``) with ``hal.clock``
    ``clock`` (None for a backend without one) runs in real time: against a
    cart not advanced in lockstep with the simulation (``hal=can``, most
    plug-in carts), or with ``hal.clock=wall``."""
    return not CARTS.get(name).lockstep or clock == "wall"
