"""Super-twisting (33): u_sw = -λ|σ|^½ sign σ + u2, with
u̇2 = -u_sw while |u_sw| > u_m, else -W sign σ (forward Euler over Ts).

=====  ====================================  =====  ===========================
gain   meaning                               unit   default (section 3.1)
=====  ====================================  =====  ===========================
lam    λ, proportional gain                  —      0.022
W      integral gain                         —      0.15
u_m    bound on |u_sw| of the integrator     m/s²   1.0
=====  ====================================  =====  ===========================

State: u2 (m/s²), the integral term.
"""

from __future__ import annotations

import dataclasses
import math

from numba import njit

from cpsmc.common.checks import require_positive
from cpsmc.controllers.base import SlidingModeController
from cpsmc.numerics.kernels import sign


@dataclasses.dataclass
class STAGains:
    lam: float = 0.022
    W: float = 0.15
    u_m: float = 1.0


class STA(SlidingModeController):
    """The super-twisting algorithm, the paper's (33)."""

    name = "sta"
    Gains = STAGains
    initial_state = (0.0,)
    state_names = ("u2",)

    @classmethod
    def check(cls, gains) -> None:
        require_positive(gains, ("lam", "W", "u_m"))

    @staticmethod
    @njit(nogil=True)
    def law(gains, state, sigma, Ts):
        sgn = sign(sigma)
        u2 = state[0]
        u_sw = -gains.lam * math.sqrt(abs(sigma)) * sgn + u2
        if abs(u_sw) > gains.u_m:
            du2 = -u_sw
        else:
            du2 = -gains.W * sgn
        state[0] = u2 + Ts * du2
        return u_sw
