"""First-order sliding mode with a boundary layer: u_sw = -h sat(σ/φ).

Inside |σ| < φ the relay becomes a high-gain linear law, which trades the
ideal sliding mode for a band of width ~φ and removes chattering (Slotine and
Sastry, Int. J. Control 38(2), 1983; Slotine and Li, *Applied Nonlinear
Control*, 1991, §7.2). φ → 0 gives back FOSMC (32).

=====  ====================================  =====  ===========================
gain   meaning                               unit   default
=====  ====================================  =====  ===========================
h      switching gain                        m/s²   1.36 (FOSMC's, section 3.1)
phi    boundary-layer width on σ             m/s    0.01
=====  ====================================  =====  ===========================

Added to cpsmc through the controller contract only (docs/controllers.md).
"""

from __future__ import annotations

import dataclasses

from numba import njit

from cpsmc.common.checks import require_positive
from cpsmc.controllers.base import SlidingModeController  # cpsmc.SlidingModeController


@dataclasses.dataclass
class BoundaryLayerGains:
    h: float = 1.36
    phi: float = 0.01


class BoundaryLayerFOSMC(SlidingModeController):
    """FOSMC with the relay replaced by a saturation of width φ."""

    name = "fosmc_bl"
    Gains = BoundaryLayerGains

    @classmethod
    def check(cls, gains) -> None:
        require_positive(gains, ("h", "phi"))

    @staticmethod
    @njit(nogil=True)
    def law(gains, state, sigma, Ts):
        s = sigma / gains.phi
        if s > 1.0:
            s = 1.0
        elif s < -1.0:
            s = -1.0
        return -gains.h * s
