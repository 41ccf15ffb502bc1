"""The paper's three sliding-mode controllers.

All three share u = (u_eq + u_sw)/b_σ (13)/(31) on the same surface (10);
they differ in the switching term u_sw:

=======  =================================================  ==============
law      switching term                                     paper eqs
=======  =================================================  ==============
FOSMC    u_sw = -h sign(σ)                                  (32)
STA      u1 = -λ|σ|^½ sign σ, u̇2 = -u_sw if |u_sw|>u_m       (33)
         else -W sign σ
ASTA     as STA with gains α (adapted) and β = 2εα;          (15)-(17)
         α̇ = ω1 √(γ1/2) sign(|σ| - μ0) while α > α_m,
         else 0 (as printed) or η > 0 (Shtessel et al. 2012)
=======  =================================================  ==============

Law (17) as printed freezes α for good once α ≤ α_m (PAPER-NOTES §4); pass
``eta > 0`` for the variant that lets α grow again.
"""

from __future__ import annotations

import math

from cpsmc import kernels
from cpsmc.controllers.base import Controller


def _positive(key: str, value: float, allow_zero: bool = False) -> float:
    value = float(value)
    ok = value >= 0 if allow_zero else value > 0
    if not (ok and math.isfinite(value)):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{key}: must be a finite number {bound}, got {value!r}")
    return value


class FOSMC(Controller):
    """First-order sliding mode (32): u_sw = -h sign(σ); h in m/s²."""

    name = "fosmc"
    law = kernels.LAW_FOSMC

    def __init__(self, surface, Ts, h: float = 1.36, u_limit: float = math.inf):
        super().__init__(surface, Ts, [_positive("h", h)], u_limit=u_limit)


class STA(Controller):
    """Super-twisting (33): gains λ (lam) and W, integrator bound u_m."""

    name = "sta"
    law = kernels.LAW_STA

    def __init__(self, surface, Ts, lam: float = 0.022, W: float = 0.15, u_m: float = 1.0,
                 u_limit: float = math.inf):
        gains = [_positive("lam", lam), _positive("W", W), _positive("u_m", u_m)]
        super().__init__(surface, Ts, gains, u_limit=u_limit)


class ASTA(Controller):
    """Adaptive super-twisting (15)-(17).

    omega1, gamma1, epsilon, mu0: adaptation gains of (17); alpha_m: the lower
    bound of α; alpha0: α at t = 0; u_m: bound on |u_st| (16); eta: α̇ (1/s²
    ·...) applied while α ≤ α_m (0 reproduces the printed law).
    """

    name = "asta"
    law = kernels.LAW_ASTA

    def __init__(self, surface, Ts, omega1: float = 1.5, gamma1: float = 2.25,
                 epsilon: float = 1.3, mu0: float = 0.15, alpha_m: float = 0.25,
                 u_m: float = 1.0, alpha0: float = 0.522, eta: float = 0.0,
                 u_limit: float = math.inf):
        gains = [_positive("omega1", omega1), _positive("gamma1", gamma1),
                 _positive("epsilon", epsilon), _positive("mu0", mu0),
                 _positive("alpha_m", alpha_m), _positive("u_m", u_m),
                 _positive("eta", eta, allow_zero=True)]
        super().__init__(surface, Ts, gains, initial_state=(0.0, _positive("alpha0", alpha0)),
                         u_limit=u_limit)
