"""Adaptive super-twisting (15)-(17): the super-twisting law with an adapted
gain α and β = 2εα.

    u_sw = -α|σ|^½ sign σ + u2,   u̇2 = -u_sw if |u_sw| > u_m else -β sign σ
    α̇ = ω1 √(γ1/2) sign(|σ| - μ0)  while α > α_m,  else 0 (as printed) or η

Law (17) as printed freezes α for good once α ≤ α_m (docs/paper.md §4);
``adaptation: shtessel`` lets α grow again at the rate ``eta`` (Shtessel,
Taleb and Plestan, Automatica 48(5), 2012).

=========  ======================================  ===========================
gain       meaning                                 default (section 3.1)
=========  ======================================  ===========================
omega1     ω1, adaptation rate                     1.5
gamma1     γ1, adaptation rate                     2.25
epsilon    ε in β = 2εα                            1.3
mu0        μ0, the |σ| band of the adaptation      0.15
alpha_m    α_m, the lower bound of α               0.25
u_m        bound on |u_sw| of the integrator       1.0 (m/s²)
alpha0     α at t = 0 (not given in section 3.1)   0.522 (section 3.2's)
adaptation ``printed`` | ``shtessel``              printed
eta        η, α̇ below α_m with ``shtessel``        0.05
=========  ======================================  ===========================

State: u2 (m/s²), α, and β = 2εα (kept beside α so that the log shows it).
"""

from __future__ import annotations

import dataclasses
import math

from numba import njit

from cpsmc.common.checks import positive, require_positive
from cpsmc.controllers.base import SlidingModeController
from cpsmc.numerics.kernels import sign

ADAPTATIONS = ("printed", "shtessel")


@dataclasses.dataclass
class ASTAGains:
    omega1: float = 1.5
    gamma1: float = 2.25
    epsilon: float = 1.3
    mu0: float = 0.15
    alpha_m: float = 0.25
    u_m: float = 1.0
    alpha0: float = 0.522
    adaptation: str = "printed"
    eta: float = 0.05


def _initial_state(gains) -> tuple:
    return (0.0, gains.alpha0, 2.0 * gains.epsilon * gains.alpha0)


class ASTA(SlidingModeController):
    """The adaptive super-twisting algorithm, the paper's (15)-(17)."""

    name = "asta"
    Gains = ASTAGains
    initial_state = staticmethod(_initial_state)
    state_names = ("u2", "alpha", "beta")

    @classmethod
    def check(cls, gains) -> None:
        require_positive(gains, ("omega1", "gamma1", "epsilon", "mu0", "alpha_m", "u_m", "alpha0"))
        if gains.adaptation not in ADAPTATIONS:
            raise ValueError(f"adaptation: must be printed or shtessel, got {gains.adaptation!r}")
        if gains.adaptation == "shtessel":
            positive("eta", gains.eta)

    @classmethod
    def law_gains(cls, gains, model, Ts) -> dict:
        values = super().law_gains(gains, model, Ts)
        if gains.adaptation == "printed":
            values["eta"] = 0.0  # law (17) as printed: α stays at α_m
        return values

    @staticmethod
    @njit(nogil=True)
    def law(gains, state, sigma, Ts):
        sgn = sign(sigma)
        u2 = state[0]
        alpha = state[1]
        beta = 2.0 * gains.epsilon * alpha
        if alpha > gains.alpha_m:
            dalpha = gains.omega1 * math.sqrt(0.5 * gains.gamma1) * sign(abs(sigma) - gains.mu0)
        else:
            dalpha = gains.eta
        u_sw = -alpha * math.sqrt(abs(sigma)) * sgn + u2
        if abs(u_sw) > gains.u_m:
            du2 = -u_sw
        else:
            du2 = -beta * sgn
        state[0] = u2 + Ts * du2
        state[1] = alpha + Ts * dalpha
        state[2] = 2.0 * gains.epsilon * state[1]
        return u_sw
