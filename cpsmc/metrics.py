"""Run metrics: integrals accumulated at every integration step, then summarised.

=====================  ====================================================  ========
key                    definition                                            unit
=====================  ====================================================  ========
ise / iae              ∫θ² dt, ∫|θ| dt over the run (34), θ reference 0      rad²·s, rad·s
ise_y / iae_y          the same on the cart position y                       m²·s, m·s
energy                 ∫u² dt of the applied force u (35)                    N²·s
energy_normalized      ∫(u/u_ref)² dt, u_ref = M_design·g (the force that     s
                       accelerates the design cart at 1 g); stated in
                       ``energy_normalization``
settling_time_s        first t after which |θ| < settle band (0.005 rad)      s
chattering             total variation of u per second, Σ|Δu| / T            N/s
u_peak                 max |u|                                               N
status                 ok | fell (|θ| > limit, or the pendulum hit the ground) |
                       diverged (non-finite) | aborted (track limit, a wheel
                       left the ground, or stopped from outside; the reason
                       is in ``abort_reason``)
fell_at_s              time of the fall or divergence, else null             s
=====================  ====================================================  ========

The paper does not say how its control input was normalised (docs/paper.md §5);
we report the raw energy and our normalised one side by side.
"""

from __future__ import annotations

import math

import numpy as np

from cpsmc import kernels

END_REASONS = {
    kernels.ST_OFF_TRACK: "track limit",
    kernels.ST_HIT_GROUND: "pendulum hit the ground",
    kernels.ST_WHEEL_LIFTED: "a wheel left the ground",
}
STATUS_NAMES = {
    kernels.ST_RUNNING: "ok",
    kernels.ST_FELL: "fell",
    kernels.ST_DIVERGED: "diverged",
    kernels.ST_OFF_TRACK: "aborted",
    kernels.ST_HIT_GROUND: "fell",
    kernels.ST_WHEEL_LIFTED: "aborted",
}


class MetricsAccumulator:
    """The accumulator array plus the limits that end a run.

    dt: integration step (s); settle_band: |θ| band for the settling time (rad); theta_limit: |θ| past
    which the pendulum has fallen (rad); y_limit: track half-length (m).
    """

    def __init__(self, dt: float, settle_band: float = 0.005, theta_limit: float = math.pi / 2,
                 y_limit: float = math.inf):
        self.dt = float(dt)
        self.acc = np.zeros(kernels.N_ACC)
        self.settle_band = float(settle_band)
        self.theta_limit = float(theta_limit)
        self.y_limit = float(y_limit)

    def summary(self, status_code: int, u_ref: float, reason: str | None = None) -> dict:
        """The metrics dict (keys in the module table)."""
        a = self.acc
        t_end = float(a[kernels.A_K]) * self.dt
        status = STATUS_NAMES[status_code] if reason is None else "aborted"
        ended_early = status_code in (kernels.ST_FELL, kernels.ST_DIVERGED, kernels.ST_HIT_GROUND)
        finite = status_code != kernels.ST_DIVERGED
        settled = status == "ok" and a[kernels.A_K_UNSETTLED] < a[kernels.A_K]

        def value(idx):
            v = float(a[idx])
            return v if (finite and math.isfinite(v)) else None

        energy = value(kernels.A_ENERGY)
        out = {
            "status": status,
            "duration_s": t_end,
            "ise": value(kernels.A_ISE_THETA),
            "iae": value(kernels.A_IAE_THETA),
            "ise_y": value(kernels.A_ISE_Y),
            "iae_y": value(kernels.A_IAE_Y),
            "energy": energy,
            "energy_normalized": None if energy is None else energy / (u_ref * u_ref),
            "energy_normalization": f"u / u_ref with u_ref = M_design * g = {u_ref:.6g} N",
            "u_ref_N": u_ref,
            "settling_time_s": float(a[kernels.A_K_UNSETTLED]) * self.dt if settled else None,
            "chattering": (float(a[kernels.A_TV_U]) / t_end) if (finite and t_end > 0) else None,
            "u_peak": value(kernels.A_U_PEAK),
            "fell_at_s": t_end if ended_early else None,
        }
        if reason is not None or status_code in END_REASONS:
            out["abort_reason"] = reason or END_REASONS[status_code]
        return out
