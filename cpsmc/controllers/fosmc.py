"""First-order sliding mode (32): u_sw = -h sign(σ).

=====  ====================================  =====  ===========================
gain   meaning                               unit   default
=====  ====================================  =====  ===========================
h      switching gain                        m/s²   1.36 (section 3.1, Table 1)
=====  ====================================  =====  ===========================
"""

from __future__ import annotations

import dataclasses

from numba import njit

from cpsmc.common.checks import positive
from cpsmc.controllers.base import SlidingModeController
from cpsmc.numerics.kernels import sign


@dataclasses.dataclass
class FOSMCGains:
    h: float = 1.36


class FOSMC(SlidingModeController):
    """First-order sliding mode, the paper's (32)."""

    name = "fosmc"
    Gains = FOSMCGains

    @classmethod
    def check(cls, gains) -> None:
        positive("h", gains.h)

    @staticmethod
    @njit(nogil=True)
    def law(gains, state, sigma, Ts):
        return -gains.h * sign(sigma)
