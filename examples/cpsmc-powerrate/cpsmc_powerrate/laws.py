"""The power-rate reaching law of Gao and Hung (IEEE Trans. Ind. Electron.
40(1), 1993) as a cpsmc controller:

    u_sw = -k |σ|^a sign(σ) - q σ

Fast far from the surface (the linear term), smooth near it (the power term,
0 < a < 1): less chattering than a relay, finite-time reaching.
"""

import dataclasses
import math

from numba import njit

import cpsmc


@dataclasses.dataclass
class PowerRateGains:
    k: float = 1.5    # m/s², gain of the power term
    a: float = 0.5    # exponent, 0 < a < 1
    q: float = 2.0    # 1/s, gain of the linear term


class PowerRate(cpsmc.SlidingModeController):
    """u_sw = -k |σ|^a sign σ - q σ."""

    Gains = PowerRateGains

    @classmethod
    def check(cls, gains):
        if not 0 < gains.a < 1:
            raise ValueError(f"a: must be between 0 and 1, got {gains.a!r}")
        for key in ("k", "q"):
            if not (math.isfinite(getattr(gains, key)) and getattr(gains, key) > 0):
                raise ValueError(f"{key}: must be a finite number > 0, got {getattr(gains, key)!r}")

    @staticmethod
    @njit(nogil=True)
    def law(gains, state, sigma, Ts):
        return -gains.k * abs(sigma) ** gains.a * math.copysign(1.0, sigma) - gains.q * sigma
