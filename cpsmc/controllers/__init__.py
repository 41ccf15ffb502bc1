"""Controllers: FOSMC (32), STA (33), ASTA (13)-(17) and an LQR baseline.

Each controller holds its own state (u2, α) and is advanced once per control
period Ts by :meth:`Controller.update`. The arithmetic is in
:func:`cpsmc.kernels.control_step`; the classes hold the gains and state.
Use :func:`make_controller` to build one by name.
"""

from cpsmc.controllers.base import Controller
from cpsmc.controllers.lqr import LQR, lqr_gain
from cpsmc.controllers.sliding import ASTA, FOSMC, STA

CONTROLLERS = {"fosmc": FOSMC, "sta": STA, "asta": ASTA, "lqr": LQR}


def make_controller(name: str, **kwargs) -> Controller:
    """Build a controller by name (``fosmc``, ``sta``, ``asta``, ``lqr``)."""
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"controller: must be one of {sorted(CONTROLLERS)}, got {name!r}") from None
    return cls(**kwargs)


__all__ = ["ASTA", "CONTROLLERS", "Controller", "FOSMC", "LQR", "STA", "lqr_gain", "make_controller"]
