"""State estimate [θ, θ̇, y, ẏ] from encoder and IMU readings.

Angle and rate: a complementary filter with gyro-bias estimation (the
"explicit complementary filter" of Mahony et al. in one axis). The gyro is
integrated; the accelerometer's gravity direction, θ_acc = atan2(−f·t, f·u),
pulls the angle with gain ``k_p`` and the bias with ``k_i``, only while the
specific force is within ``gate`` of g (the cart is not accelerating hard).
Position and velocity: an alpha-beta tracking filter on the encoder position
(a differentiator with noise rejection). The filter behaves the same at any
control period: k_p and k_i are per second, and the alpha-beta gains, tuned
at ``gains_Ts`` (100 Hz), are turned into the gains that give the same
continuous-time poles at the period in use (:func:`alpha_beta_at`; per-step
gains kept as they are would give a 1 kHz loop a tenfold faster, noisier
velocity).
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from cpsmc.hal.sensors import EncoderReading, ImuReading, SensorSpec


def alpha_beta_at(Ts: float, alpha: float, beta: float, gains_Ts: float) -> tuple[float, float]:
    """Alpha-beta gains at period ``Ts`` (s) whose error dynamics have the same
    continuous-time poles as ``(alpha, beta)`` at ``gains_Ts``. The error
    dynamics' characteristic polynomial is z² − (2 − α − β)·z + (1 − α)."""
    if Ts == gains_Ts:
        return alpha, beta
    poles = np.roots([1.0, -(2.0 - alpha - beta), 1.0 - alpha]).astype(complex)
    z = np.exp(np.log(poles) * (Ts / gains_Ts))
    a1, a0 = -(z[0] + z[1]).real, (z[0] * z[1]).real
    alpha_new = 1.0 - a0
    return float(alpha_new), float(2.0 - alpha_new + a1)


class StateEstimator:
    """Call :meth:`update` once per control period of ``Ts`` seconds."""

    def __init__(self, spec: SensorSpec, Ts: float, g: float, k_p: float = 1.0, k_i: float = 0.1,
                 gate: float = 0.5, alpha: float = 0.7, beta: float = 0.35, gains_Ts: float = 0.01):
        self.spec, self.Ts, self.g = spec, Ts, g
        self.k_p, self.k_i, self.gate = k_p, k_i, gate
        self.alpha, self.beta = alpha_beta_at(Ts, alpha, beta, gains_Ts)
        self.theta = 0.0
        self.bias = 0.0
        self.y = 0.0
        self.v = 0.0
        self._counts0: Optional[int] = None
        self._started = False
        self.accel = 0.0       # cart acceleration estimate, m/s²
        self._rate_prev = 0.0
        self.x = np.zeros(4)  # the latest estimate [θ, θ̇, y, ẏ]

    def position(self, enc: EncoderReading) -> float:
        if self._counts0 is None:
            self._counts0 = enc.counts
        return (enc.counts - self._counts0) / self.spec.cpr * 2 * math.pi * self.spec.wheel_radius

    def update(self, enc: EncoderReading, imu: ImuReading) -> np.ndarray:
        Ts = self.Ts
        # alpha-beta filter on the encoder position; its velocity's change is
        # the cart acceleration the accelerometer also feels
        y_meas = self.position(enc)
        if not self._started:
            self.y = y_meas
        y_pred = self.y + Ts * self.v
        residual = y_meas - y_pred
        self.y = y_pred + self.alpha * residual
        v_new = self.v + self.beta / Ts * residual
        self.accel = (v_new - self.v) / Ts
        self.v = v_new
        rate = imu.gyro - self.bias
        theta_dd = (rate - self._rate_prev) / Ts if self._started else 0.0
        self._rate_prev = rate
        # gravity direction, with the cart's and the mount's own acceleration removed
        r = self.spec.imu_mount
        s, c = math.sin(self.theta), math.cos(self.theta)
        g_t = imu.accel_t - self.accel * c - r * theta_dd
        g_u = imu.accel_u - self.accel * s + r * rate * rate
        theta_acc = math.atan2(-g_t, g_u)
        if not self._started:  # start from the first reading
            self.theta, self._started = theta_acc, True
        self.theta += Ts * rate
        if abs(math.hypot(g_t, g_u) - self.g) < self.gate * self.g:
            error = theta_acc - self.theta
            self.theta += self.k_p * Ts * error
            self.bias -= self.k_i * Ts * error
        self.x[:] = (self.theta, rate, self.y, self.v)
        return self.x
