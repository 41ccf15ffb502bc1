"""Scenarios: what happens to the plant during a run (never to the controller).

A scenario is a name and a list of *plant events*. Every event type is
registered (:data:`EVENTS`, extended through the entry-point group
``cpsmc.events`` or :func:`register_event`) and does one of two things from
a start time on: change the plant's parameters (persistently), or push the
cart with a force (for a while). Any number of events, of any types, make one
run's scenario.

=============  =============================================================
scenario       events (defaults; every value is configurable)
=============  =============================================================
nominal        none
uncertainty    ``mass_change``: from ``start_s`` = 3 s the masses named by
               ``masses`` (``both`` | ``pendulum`` | ``cart``) are multiplied
               by ``factor`` = 1.6. The paper says only "changing its masses
               with 60% starting from 3 seconds" (docs/paper.md §5).
disturbance    ``force_pulse``: ``amplitude_N`` = 5 N on the cart for
               ``duration_s`` = 10 ms from ``start_s`` = 3 s. The paper says
               only "an impulse signal is injected at 3 sec".
=============  =============================================================

``scenario.events`` adds events to any scenario, e.g.
``'+scenario.events=[{kind: force_pulse, start_s: 6, amplitude_N: -3}]'``.

The plant sees a scenario as a *schedule*: segments of integration steps,
each with its parameters and its external force (:class:`Schedule`). Event
times are rounded to whole integration steps so that runs are deterministic
and independent of floating-point accumulation of time.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, ClassVar, Optional

import numpy as np

from cpsmc.common.registry import Registry
from cpsmc.core.model import CartPoleModel, CartPoleParams
from cpsmc.numerics.kernels import NEVER

MASS_SELECTIONS = ("both", "pendulum", "cart")


def _check(key: str, ok: bool, what: str, value) -> None:
    if not ok:
        raise ValueError(f"{key}: must be {what}, got {value!r}")


def _start(value) -> None:
    _check("start_s", isinstance(value, (int, float)) and math.isfinite(value) and value >= 0,
           "a number >= 0", value)


@dataclasses.dataclass(frozen=True)
class PlantEvent:
    """Base of a registered plant event: ``kind`` names it in configs; it acts
    from ``start_s`` (s). Subclasses override :meth:`apply` (a parameter
    change, from ``start_s`` on) or :meth:`force` (a force on the cart
    between ``start_s`` and :meth:`end_s`)."""

    kind: ClassVar[str] = ""
    start_s: float = 0.0

    def __post_init__(self):
        _start(self.start_s)

    def end_s(self) -> float:
        """When the event stops acting (s); inf for a parameter change."""
        return math.inf

    def apply(self, params: CartPoleParams) -> CartPoleParams:
        """The parameters once the event has happened (unchanged by default)."""
        return params

    def force(self) -> float:
        """The force on the cart while the event acts (N; 0 by default)."""
        return 0.0

    def describe(self) -> str:
        return f"{self.kind} at t = {self.start_s:g} s"


#: Registered plant event types, by ``kind``.
EVENTS: Registry = Registry("plant event", "cpsmc.events", key=lambda cls: cls.kind)


def register_event(cls):
    """Register a :class:`PlantEvent` subclass under its ``kind`` (usable as a decorator)."""
    return EVENTS.register(cls)


@register_event
@dataclasses.dataclass(frozen=True)
class MassChange(PlantEvent):
    """Masses multiplied by ``factor`` from ``start_s`` (s) on."""

    kind: ClassVar[str] = "mass_change"
    start_s: float = 3.0
    masses: str = "both"
    factor: float = 1.6

    def __post_init__(self):
        super().__post_init__()
        _check("masses", self.masses in MASS_SELECTIONS, f"one of {MASS_SELECTIONS}", self.masses)
        _check("factor", isinstance(self.factor, (int, float)) and math.isfinite(self.factor)
               and self.factor > 0, "a number > 0", self.factor)

    def apply(self, params: CartPoleParams) -> CartPoleParams:
        m_factor = self.factor if self.masses in ("both", "pendulum") else 1.0
        M_factor = self.factor if self.masses in ("both", "cart") else 1.0
        return params.scaled(m_factor, M_factor)

    def describe(self) -> str:
        return f"{self.masses} mass(es) x{self.factor:g} from t = {self.start_s:g} s"


@register_event
@dataclasses.dataclass(frozen=True)
class ForcePulse(PlantEvent):
    """A rectangular force pulse on the cart: ``amplitude_N`` for ``duration_s`` from ``start_s``."""

    kind: ClassVar[str] = "force_pulse"
    start_s: float = 3.0
    duration_s: float = 0.01
    amplitude_N: float = 5.0

    def __post_init__(self):
        super().__post_init__()
        _check("duration_s", isinstance(self.duration_s, (int, float)) and math.isfinite(self.duration_s)
               and self.duration_s > 0, "a number > 0", self.duration_s)
        _check("amplitude_N", isinstance(self.amplitude_N, (int, float))
               and math.isfinite(self.amplitude_N), "a finite number", self.amplitude_N)

    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def force(self) -> float:
        return float(self.amplitude_N)

    def describe(self) -> str:
        return (f"force pulse {self.amplitude_N:g} N on the cart for {self.duration_s * 1e3:g} ms "
                f"from t = {self.start_s:g} s")


def make_event(spec: dict) -> PlantEvent:
    """An event from its config dict ``{kind: ..., field: value, ...}``."""
    spec = dict(spec)
    kind = spec.pop("kind", None)
    try:
        cls = EVENTS.get(kind)
    except ValueError as exc:  # the registry names its own key ("name: no plant event ..."); here it is kind
        raise ValueError("kind" + str(exc).removeprefix("name")) from None
    fields = {f.name for f in dataclasses.fields(cls)}
    for key in spec:
        if key not in fields:
            raise ValueError(f"{key}: unknown key of a {kind} event (it has {sorted(fields)})")
    try:
        return cls(**spec)
    except TypeError as exc:
        raise ValueError(f"kind: {kind}: {exc}") from None


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A named list of plant events."""

    name: str = "nominal"
    events: tuple = ()

    def describe(self) -> str:
        parts = [e.describe() for e in self.events]
        return f"{self.name}: " + ("; ".join(parts) if parts else "no events")

    def first(self, cls) -> Optional[PlantEvent]:
        """The first event of type ``cls``, or None."""
        return next((e for e in self.events if isinstance(e, cls)), None)


@dataclasses.dataclass(frozen=True)
class Schedule:
    """A scenario in integration steps for a plant with step ``dt``: segment j
    holds for ``k[j] <= step < k[j + 1]`` with parameters ``params[j]`` and
    external force ``force[j]`` (N) on the cart. ``k[0] == 0``."""

    k: np.ndarray          # (n,) int64 segment starts
    params: tuple          # (n,) CartPoleParams
    force: np.ndarray      # (n,) float64, N
    times: tuple           # (step, kind, detail) of every event boundary, for the log

    def packed(self, convention: str) -> np.ndarray:
        """(n, N_PARAMS) parameter arrays of the kernels, one per segment."""
        return np.array([CartPoleModel(p, convention).packed() for p in self.params])

    def segment(self, step: int) -> int:
        return int(np.searchsorted(self.k, step, side="right") - 1)

    def force_at(self, step: int) -> float:
        return float(self.force[self.segment(step)])

    def params_at(self, step: int) -> CartPoleParams:
        return self.params[self.segment(step)]


def _steps(t: float, dt: float) -> int:
    return NEVER if math.isinf(t) else int(round(t / dt))


def schedule(scenario: Scenario, params: CartPoleParams, dt: float) -> Schedule:
    """Turn a scenario into segments of integration steps of ``dt`` (s)."""
    spans = []
    for event in scenario.events:
        k0 = _steps(event.start_s, dt)
        k1 = NEVER if math.isinf(event.end_s()) else k0 + max(1, int(round((event.end_s() - event.start_s) / dt)))
        spans.append((k0, k1, event))
    bounds = sorted({0, *(k0 for k0, _, _ in spans), *(k1 for _, k1, _ in spans if k1 != NEVER)})
    seg_params, seg_force = [], []
    for b in bounds:
        p = params
        for k0, _, event in sorted(spans, key=lambda s: s[0]):
            if k0 <= b:
                p = event.apply(p)
        seg_params.append(p)
        seg_force.append(sum(e.force() for k0, k1, e in spans if k0 <= b < k1))
    times = []
    for k0, k1, event in spans:
        if event.force() != 0.0 or event.end_s() != math.inf:
            times.append((k0, f"{event.kind}_start", event.describe()))
            times.append((k1, f"{event.kind}_end", f"{event.kind} off"))
        else:
            times.append((k0, event.kind, event.describe()))
    return Schedule(np.array(bounds, dtype=np.int64), tuple(seg_params),
                    np.array(seg_force, dtype=np.float64), tuple(sorted(times)))


#: Named scenarios: name → the events they start from (the config's keys fill them in).
SCENARIOS: dict[str, Callable[..., tuple]] = {
    "nominal": lambda **kw: (),
    "uncertainty": lambda **kw: (MassChange(**kw),),
    "disturbance": lambda **kw: (ForcePulse(**kw),),
}


def make_scenario(name: str, events: tuple | list = (), **fields) -> Scenario:
    """A scenario by name, its own event filled with ``fields``, plus ``events``
    (PlantEvents or config dicts)."""
    if name not in SCENARIOS:
        raise ValueError(f"name: must be one of {sorted(SCENARIOS)}, got {name!r}")
    extra = tuple(e if isinstance(e, PlantEvent) else make_event(e) for e in events)
    return Scenario(name, SCENARIOS[name](**fields) + extra)


def scenario_of(kind: str, values: dict) -> Scenario:
    """The paper's scenario ``kind`` with these event values: ``"uncertainty"`` a
    :class:`MassChange`, ``"disturbance"`` a :class:`ForcePulse` (the fields of
    either, SI units)."""
    event = MassChange(**values) if kind == "uncertainty" else ForcePulse(**values)
    return Scenario(kind, (event,))
