"""DC motors and the drivetrain that turns a cart force into motor voltages.

Each driven axle (a pair of wheels of radius ``r``) has one brushed DC motor
behind a gearbox of ratio ``gear`` (motor turns per wheel turn). Armature
inductance is neglected (electrical time constant ≪ 10 ms control period):

=========  =============================================  ==========
symbol     meaning                                        unit
=========  =============================================  ==========
V          armature voltage, clamped to ±V_max            V
R          armature resistance                            Ω
K_t, K_e   torque constant, back-EMF constant             N·m/A, V·s/rad
ω_m        motor speed = gear · ω_wheel                   rad/s
i          (V − K_e ω_m) / R                              A
τ_wheel    gear · (K_t i − b_m ω_m − τ_c sign(ω_m))       N·m
=========  =============================================  ==========

The drivetrain inverts that model once per control period: a cart force F
(N) is shared equally by the axles, τ_wheel = F r / n_axles, and the voltage
that gives this torque at the present wheel speed is
V = R (τ_wheel / gear + b_m ω_m + τ_c sign(ω_m)) / K_t + K_e ω_m, then
clamped. Saturation is reported, never hidden: the plant logs every voltage
and whether it was clamped.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cpsmc.common.checks import require_non_negative, require_positive


@dataclasses.dataclass(frozen=True)
class DCMotor:
    """One geared DC motor (see the module table). Defaults: a 12 V gear motor
    that gives 15 N of stall force per axle on 4 cm wheels and a no-load cart
    speed of 4.8 m/s (so back-EMF damping, stall force / no-load speed, stays
    small beside the cart's inertia over a 10 ms control period)."""

    R: float = 2.0          # Ω
    K_t: float = 0.02       # N·m/A
    K_e: float = 0.02       # V·s/rad
    gear: float = 5.0       # motor turns per wheel turn
    V_max: float = 12.0     # V
    b_m: float = 0.0        # viscous friction at the motor shaft, N·m·s/rad
    tau_c: float = 0.0      # Coulomb friction at the motor shaft, N·m

    def __post_init__(self):
        require_positive(self, ("R", "K_t", "K_e", "gear", "V_max"), prefix="motor.")
        require_non_negative(self, ("b_m", "tau_c"), prefix="motor.")

    def wheel_torque(self, V: float, omega_wheel: float) -> tuple[float, float]:
        """(torque on the wheel N·m, armature current A) at voltage V and wheel speed (rad/s)."""
        omega_m = self.gear * omega_wheel
        current = (V - self.K_e * omega_m) / self.R
        friction = self.b_m * omega_m + (math.copysign(self.tau_c, omega_m) if omega_m != 0.0 else 0.0)
        return self.gear * (self.K_t * current - friction), current

    def voltage_for(self, torque_wheel: float, omega_wheel: float) -> float:
        """Unclamped voltage (V) that gives ``torque_wheel`` (N·m) at this wheel speed (rad/s)."""
        omega_m = self.gear * omega_wheel
        friction = self.b_m * omega_m + (math.copysign(self.tau_c, omega_m) if omega_m != 0.0 else 0.0)
        current = (torque_wheel / self.gear + friction) / self.K_t
        return self.R * current + self.K_e * omega_m


@dataclasses.dataclass
class Drivetrain:
    """Cart force → one voltage per axle (equal torque sharing), with clamping.

    ``voltages`` returns the clamped voltages and fills :attr:`saturated`
    (one flag per axle) and :attr:`requested` (the unclamped voltages)."""

    motor: DCMotor
    wheel_radius: float
    n_axles: int = 2

    def __post_init__(self):
        require_positive(self, ("wheel_radius",))
        self.requested = np.zeros(self.n_axles)
        self.saturated = np.zeros(self.n_axles, dtype=bool)

    def voltages(self, force: float, wheel_speeds: np.ndarray) -> np.ndarray:
        """Voltages (V) for the cart force ``force`` (N) at these wheel speeds (rad/s)."""
        torque = force * self.wheel_radius / self.n_axles
        vmax = self.motor.V_max
        out = np.empty(self.n_axles)
        for i in range(self.n_axles):
            v = self.motor.voltage_for(torque, float(wheel_speeds[i]))
            self.requested[i] = v
            self.saturated[i] = abs(v) > vmax
            out[i] = min(vmax, max(-vmax, v))
        return out
