"""The twisting algorithm, a second-order sliding mode (Levant, "Sliding order
and sliding accuracy in sliding mode control", Int. J. Control 58(6), 1993;
Fridman and Levant, in *Sliding Mode Control in Engineering*, 2002, ch. 3).

σ has relative degree 1 in u, so the twisting law acts on the derivative of
the switching term, which makes σ and σ̇ vanish together (a 2-sliding mode)
with a continuous u_sw:

    u̇_sw = -u_sw                   while |u_sw| > u_m
           -V_M sign σ              when σ σ̇ > 0 (moving away from σ = 0)
           -V_m sign σ              otherwise

The sign of σ̇ is that of the last sampled difference σ_k - σ_{k-1}, which
is all the law needs (no differentiator). Forward Euler over Ts.

=====  ==========================================  ======  =================
gain   meaning                                     unit    default
=====  ==========================================  ======  =================
V_m    rate towards σ = 0 when approaching it      m/s³    4.0
V_M    rate when moving away (V_M > V_m)           m/s³    12.0
u_m    bound on |u_sw|                             m/s²    2.0
=====  ==========================================  ======  =================

State: u_sw (m/s²), the previous σ, and whether there is one (0 or 1).
Added to cpsmc through the controller contract only (docs/controllers.md).
"""

from __future__ import annotations

import dataclasses

from numba import njit

from cpsmc.common.checks import require_positive
from cpsmc.controllers.base import SlidingModeController  # cpsmc.SlidingModeController
from cpsmc.numerics.kernels import sign


@dataclasses.dataclass
class TwistingGains:
    V_m: float = 4.0
    V_M: float = 12.0
    u_m: float = 2.0


class Twisting(SlidingModeController):
    """Levant's twisting algorithm on the derivative of u_sw."""

    name = "twisting"
    Gains = TwistingGains
    initial_state = (0.0, 0.0, 0.0)
    state_names = ("u_sw", "sigma_prev", "started")

    @classmethod
    def check(cls, gains) -> None:
        require_positive(gains, ("V_m", "V_M", "u_m"))
        if not gains.V_M > gains.V_m:
            raise ValueError(f"V_M: must be > V_m = {gains.V_m:g} (the twisting condition), got {gains.V_M!r}")

    @staticmethod
    @njit(nogil=True)
    def law(gains, state, sigma, Ts):
        u = state[0]
        dsigma = sigma - state[1] if state[2] > 0.0 else 0.0
        if abs(u) > gains.u_m:
            du = -u
        elif sigma * dsigma > 0.0:
            du = -gains.V_M * sign(sigma)
        else:
            du = -gains.V_m * sign(sigma)
        state[0] = u + Ts * du
        state[1] = sigma
        state[2] = 1.0
        return u
