"""Sensor readings and the simulated sensors that make them from any plant.

==========  ===========================================================  ==========
reading     fields                                                       units
==========  ===========================================================  ==========
Encoder     counts (accumulated, quadrature), t (sample time)           counts, s
Imu         gyro (rate about the pivot axis, + as θ grows), accel_t,     rad/s,
            accel_u (specific force along the rod's tangent and axis),   m/s², s
            t (sample time)
==========  ===========================================================  ==========

The IMU sits on the pendulum at ``mount`` (m) from the pivot. For the upright
convention its specific force is f = a_mount + (0, g), read along the
tangent t = (cos θ, −sin θ) and the axis u = (sin θ, cos θ):
f·t = ÿ cos θ + r θ̈ − g sin θ, f·u = ÿ sin θ − r θ̇² + g cos θ.

``hal.sensors=realistic`` adds to each: encoder quantisation (``cpr`` counts
per wheel turn); IMU white noise, a constant bias, a sample rate and a
latency (reading the plant's history at physics-step resolution). All noise
comes from the run's one seeded generator.
"""

from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from cpsmc.common.checks import require_non_negative, require_positive


@dataclasses.dataclass(frozen=True)
class EncoderReading:
    counts: int
    t: float


@dataclasses.dataclass(frozen=True)
class ImuReading:
    gyro: float
    accel_t: float
    accel_u: float
    t: float


@dataclasses.dataclass(frozen=True)
class SensorSpec:
    """Realistic sensor parameters (defaults: a 2048-count quadrature encoder
    and a MEMS IMU at 1 kHz with 1 ms latency)."""

    cpr: int = 2048                 # encoder counts per wheel turn
    wheel_radius: float = 0.04      # m, the encoder's wheel (a virtual one on the ode plant)
    imu_mount: float = 0.02         # m from the pivot, along the rod
    gyro_noise: float = 0.003       # rad/s, std per sample
    gyro_bias: float = 0.01         # rad/s
    accel_noise: float = 0.05       # m/s², std per sample
    accel_bias: float = 0.02        # m/s², on both axes
    imu_rate_hz: float = 1000.0
    imu_latency_s: float = 0.001

    def __post_init__(self):
        require_positive(self, ("wheel_radius", "imu_rate_hz"))
        require_non_negative(self, ("imu_mount", "gyro_noise", "accel_noise", "imu_latency_s"))
        for key in ("gyro_bias", "accel_bias"):
            if not math.isfinite(getattr(self, key)):
                raise ValueError(f"{key}: must be a finite number, got {getattr(self, key)!r}")
        if not (isinstance(self.cpr, int) and self.cpr >= 1):
            raise ValueError(f"cpr: must be an integer >= 1, got {self.cpr!r}")


def specific_force(x, theta_dd: float, y_dd: float, mount: float, g: float) -> tuple[float, float]:
    """(f·t, f·u) of an accelerometer at ``mount`` on the pendulum (see the module doc)."""
    theta, dtheta = x[0], x[1]
    s, c = math.sin(theta), math.cos(theta)
    f_t = y_dd * c + mount * theta_dd - g * s
    f_u = y_dd * s - mount * dtheta * dtheta + g * c
    return f_t, f_u


class SimSensors:
    """Encoder and IMU readings made from a plant, ideal or realistic.

    Call :meth:`record` after every physics step (the IMU's history) and
    :meth:`read` at a control instant."""

    def __init__(self, plant, spec: SensorSpec, rng: np.random.Generator, g: float,
                 realistic: bool = True):
        self.plant, self.spec, self.rng, self.g = plant, spec, rng, g
        self.realistic = realistic
        depth = int(math.ceil(spec.imu_latency_s / plant.dt)) + int(math.ceil(1.0 / (spec.imu_rate_hz * plant.dt))) + 2
        self._history: collections.deque = collections.deque(maxlen=max(depth, 2))
        self.record()

    def reset(self) -> None:
        """Forget the history (the plant was reset)."""
        self._history.clear()
        self.record()

    def record(self) -> None:
        p = self.plant
        theta_dd, y_dd = p.accelerations()
        f_t, f_u = specific_force(p.state, theta_dd, y_dd, self.spec.imu_mount, self.g)
        self._history.append((p.k, float(p.state[1]), f_t, f_u))

    def _imu_sample(self) -> tuple[int, float, float, float]:
        """The newest history entry at or before now − latency on the IMU's sample grid."""
        p, spec = self.plant, self.spec
        if not self.realistic:
            return self._history[-1]
        step_rate = max(1, int(round(1.0 / (spec.imu_rate_hz * p.dt))))
        k_target = p.k - int(round(spec.imu_latency_s / p.dt))
        k_target -= k_target % step_rate
        for entry in reversed(self._history):
            if entry[0] <= k_target:
                return entry
        return self._history[0]

    def read(self) -> tuple[EncoderReading, ImuReading]:
        p, spec = self.plant, self.spec
        turns = p.wheel_angle(spec.wheel_radius) / (2 * math.pi)
        counts = int(math.floor(turns * spec.cpr)) if self.realistic else turns * spec.cpr
        k, gyro, f_t, f_u = self._imu_sample()
        if self.realistic:
            n = self.rng.standard_normal(3)
            gyro += spec.gyro_bias + spec.gyro_noise * n[0]
            f_t += spec.accel_bias + spec.accel_noise * n[1]
            f_u += spec.accel_bias + spec.accel_noise * n[2]
        return EncoderReading(counts, p.t), ImuReading(gyro, f_t, f_u, k * p.dt)
