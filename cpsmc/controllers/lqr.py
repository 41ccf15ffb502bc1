"""LQR baseline: discrete-time LQR on the design model's linearisation.

The gain is computed for the zero-order-hold discretisation at the
controller's own period Ts, so it is right for 100 Hz sampling and tends to
the continuous LQR as Ts → 0. Q weighs (θ, θ̇, y, ẏ), R the force (1/N²).
"""

from __future__ import annotations

import dataclasses
import math
from typing import List

import numpy as np
from numba import njit

from cpsmc.common.checks import positive
from cpsmc.controllers.base import Controller
from cpsmc.core.model import CartPoleModel


def lqr_gain(model: CartPoleModel, Ts: float, Q=(100.0, 1.0, 10.0, 1.0), R: float = 1.0) -> np.ndarray:
    """K (1×4) such that u = -K x minimises Σ xᵀQx + R u² for the ZOH model at Ts."""
    A, B = model.linearise()
    Q = np.diag(np.asarray(Q, dtype=float))
    if Q.shape != (4, 4) or np.any(np.diag(Q) < 0):
        raise ValueError("Q: need four weights >= 0 for (theta, dtheta, y, dy)")
    if not R > 0:
        raise ValueError(f"R: must be > 0, got {R!r}")
    # Exact ZOH discretisation through the augmented matrix exponential.
    aug = np.zeros((5, 5))
    aug[:4, :4] = A
    aug[:4, 4] = B
    import scipy.linalg  # only when an LQR is built (importing it would slow every start)

    phi = scipy.linalg.expm(aug * Ts)
    Ad, Bd = phi[:4, :4], phi[:4, 4:5]
    Rm = np.array([[R]])
    try:
        P = scipy.linalg.solve_discrete_are(Ad, Bd, Q, Rm)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"Q: no stabilising LQR gain for these weights with R = {R:g} "
                         f"({str(exc).rstrip('.')})") from None
    K = np.linalg.solve(Rm + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    return K.ravel()


@dataclasses.dataclass
class LQRGains:
    Q: List[float] = dataclasses.field(default_factory=lambda: [100.0, 1.0, 10.0, 1.0])
    R: float = 1.0


class LQR(Controller):
    """u = -K x, K from the discrete Riccati equation at Ts on the design
    model. The surface is carried only to log σ and u_eq for comparison."""

    name = "lqr"
    Gains = LQRGains
    law_fields = ("k_theta", "k_dtheta", "k_y", "k_dy")

    @classmethod
    def check(cls, gains) -> None:
        if len(gains.Q) != 4 or not all(math.isfinite(q) and q >= 0 for q in gains.Q):
            raise ValueError(f"Q: need four finite weights >= 0 for (theta, dtheta, y, dy), got {list(gains.Q)}")
        positive("R", gains.R)

    @classmethod
    def law_gains(cls, gains, model, Ts) -> dict:
        if model is None:
            raise ValueError("model: LQR designs its gain on the design model; pass model=")
        return dict(zip(cls.law_fields, (float(k) for k in lqr_gain(model, Ts, gains.Q, gains.R))))

    @staticmethod
    @njit(nogil=True)
    def law(gains, state, x, Ts):
        return -(gains.k_theta * x[0] + gains.k_dtheta * x[1] + gains.k_y * x[2] + gains.k_dy * x[3])
