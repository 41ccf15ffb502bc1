"""Scenarios: what happens to the plant during a run (never to the controller).

=============  =============================================================
scenario       event (defaults; every value is configurable)
=============  =============================================================
nominal        none
uncertainty    from ``start_s`` = 3 s the masses named by ``masses``
               (``both`` | ``pendulum`` | ``cart``) are multiplied by
               ``factor`` = 1.6. The paper says only "changing its masses
               with 60% starting from 3 seconds" (PAPER-NOTES §5).
disturbance    a force pulse of ``amplitude_N`` = 5 N on the cart for
               ``duration_s`` = 10 ms from ``start_s`` = 3 s. The paper says
               only "an impulse signal is injected at 3 sec".
=============  =============================================================

Event times are rounded to whole integration steps so that runs are
deterministic and independent of floating-point accumulation of time.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

from cpsmc.model import CartPoleParams

MASS_SELECTIONS = ("both", "pendulum", "cart")


def _check(key: str, ok: bool, what: str, value) -> None:
    if not ok:
        raise ValueError(f"{key}: must be {what}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class MassChange:
    """Masses multiplied by ``factor`` from ``start_s`` (s) on."""

    start_s: float = 3.0
    masses: str = "both"
    factor: float = 1.6

    def __post_init__(self):
        _check("start_s", math.isfinite(self.start_s) and self.start_s >= 0, "a number >= 0", self.start_s)
        _check("masses", self.masses in MASS_SELECTIONS, f"one of {MASS_SELECTIONS}", self.masses)
        _check("factor", math.isfinite(self.factor) and self.factor > 0, "a number > 0", self.factor)

    def apply(self, params: CartPoleParams) -> CartPoleParams:
        m_factor = self.factor if self.masses in ("both", "pendulum") else 1.0
        M_factor = self.factor if self.masses in ("both", "cart") else 1.0
        return params.scaled(m_factor, M_factor)

    def describe(self) -> str:
        return f"{self.masses} mass(es) x{self.factor:g} from t = {self.start_s:g} s"


@dataclasses.dataclass(frozen=True)
class ForcePulse:
    """A rectangular force pulse on the cart: ``amplitude_N`` for ``duration_s`` from ``start_s``."""

    start_s: float = 3.0
    duration_s: float = 0.01
    amplitude_N: float = 5.0

    def __post_init__(self):
        _check("start_s", math.isfinite(self.start_s) and self.start_s >= 0, "a number >= 0", self.start_s)
        _check("duration_s", math.isfinite(self.duration_s) and self.duration_s > 0, "a number > 0",
               self.duration_s)
        _check("amplitude_N", math.isfinite(self.amplitude_N), "a finite number", self.amplitude_N)

    def describe(self) -> str:
        return (f"force pulse {self.amplitude_N:g} N on the cart for {self.duration_s * 1e3:g} ms "
                f"from t = {self.start_s:g} s")


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A named set of plant events."""

    name: str = "nominal"
    mass_change: Optional[MassChange] = None
    force_pulse: Optional[ForcePulse] = None

    def describe(self) -> str:
        parts = [e.describe() for e in (self.mass_change, self.force_pulse) if e is not None]
        return f"{self.name}: " + ("; ".join(parts) if parts else "no events")


@dataclasses.dataclass(frozen=True)
class StepEvents:
    """A scenario in integration steps for a plant with step ``dt``: parameters
    switch to ``params_after`` at step ``k_change``; ``f_pulse`` (N) acts for
    ``k_pulse0 <= k < k_pulse1``."""

    params_after: CartPoleParams
    k_change: int
    k_pulse0: int
    k_pulse1: int
    f_pulse: float

    def force_at(self, k: int) -> float:
        return self.f_pulse if self.k_pulse0 <= k < self.k_pulse1 else 0.0

    def params_at(self, k: int, params_before: CartPoleParams) -> CartPoleParams:
        return params_before if k < self.k_change else self.params_after


NEVER = 2**62


def step_events(scenario: Scenario, params: CartPoleParams, dt: float) -> StepEvents:
    """Turn a scenario into step indices for a plant integrated with step dt (s)."""
    if scenario.mass_change is not None:
        after = scenario.mass_change.apply(params)
        k_change = int(round(scenario.mass_change.start_s / dt))
    else:
        after, k_change = params, NEVER
    if scenario.force_pulse is not None:
        pulse = scenario.force_pulse
        k0 = int(round(pulse.start_s / dt))
        k1 = k0 + max(1, int(round(pulse.duration_s / dt)))
        f = float(pulse.amplitude_N)
    else:
        k0 = k1 = NEVER
        f = 0.0
    return StepEvents(after, k_change, k0, k1, f)


def make_scenario(name: str, mass_change: Optional[dict] = None,
                  force_pulse: Optional[dict] = None) -> Scenario:
    """A scenario by name with its defaults, any field overridden by the dicts."""
    if name == "nominal":
        return Scenario(name)
    if name == "uncertainty":
        return Scenario(name, mass_change=MassChange(**(mass_change or {})))
    if name == "disturbance":
        return Scenario(name, force_pulse=ForcePulse(**(force_pulse or {})))
    raise ValueError(f"scenario: must be one of ['disturbance', 'nominal', 'uncertainty'], got {name!r}")
