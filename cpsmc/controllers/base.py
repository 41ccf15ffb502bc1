"""The controller contract: what a control law supplies, and what cpsmc does with it.

A controller is a class; cpsmc builds one instance per run and advances it
once per control period Ts. The class supplies:

====================  ========================================================
attribute             meaning
====================  ========================================================
``Gains``             a dataclass or NamedTuple whose fields all have defaults:
                      the Hydra schema (``controller.<field>=...``)
``law``               a static function ``law(gains, state, sigma, Ts) -> u_sw``
                      (:class:`SlidingModeController`) or
                      ``law(gains, state, x, Ts) -> u`` (:class:`Controller`);
                      ``gains`` is read by name (``gains.k``), ``state`` is a
                      float64 array the law advances in place. Decorate it
                      with ``numba.njit`` and every engine compiles it in.
``initial_state``     the state at t = 0: a tuple of floats (maybe empty), or
                      a function of the gains returning one
``state_names``       optional names of the state entries (logged on
                      ``/controller/control``; default s0, s1, ...)
``check``             optional classmethod ``check(gains)``: raise
                      ``ValueError("field: what is wrong")`` for bad gains
``law_fields``,       optional design step: the law then receives
``law_gains``         ``law_gains(gains, model, Ts)`` (a dict over
                      ``law_fields``) instead of the Gains' float fields (LQR
                      solves its Riccati equation here)
``plant_gains``       optional default gains per plant backend:
                      ``{"pymunk": {"h": 2.3}}``
====================  ========================================================

For a :class:`SlidingModeController` cpsmc computes σ = S·x (10), the
equivalent control u_eq = Keq·x (14) and the scaling 1/b_σ (13):
u = (u_eq + u_sw)/b_σ. Saturation at ``u_limit`` and the metrics are the
loop's. See docs/controllers.md for a complete plug-in.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any, ClassVar, Optional

import numpy as np

from cpsmc.common.checks import positive
from cpsmc.core.surface import SlidingSurface
from cpsmc.numerics import kernels


def gain_fields(gains_cls) -> list[tuple[str, Any, Any]]:
    """(name, type, default) of every field of a Gains dataclass or NamedTuple."""
    if dataclasses.is_dataclass(gains_cls):
        hints = typing.get_type_hints(gains_cls)
        out = []
        for f in dataclasses.fields(gains_cls):
            if f.default is not dataclasses.MISSING:
                default = f.default
            elif f.default_factory is not dataclasses.MISSING:
                default = f.default_factory()
            else:
                raise TypeError(f"{gains_cls.__qualname__}.{f.name}: every gain needs a default")
            out.append((f.name, hints.get(f.name, Any), default))
        return out
    if isinstance(gains_cls, type) and issubclass(gains_cls, tuple) and hasattr(gains_cls, "_fields"):
        hints = typing.get_type_hints(gains_cls)
        defaults = getattr(gains_cls, "_field_defaults", {})
        missing = [f for f in gains_cls._fields if f not in defaults]
        if missing:
            raise TypeError(f"{gains_cls.__qualname__}.{missing[0]}: every gain needs a default")
        return [(f, hints.get(f, Any), defaults[f]) for f in gains_cls._fields]
    raise TypeError(f"Gains must be a dataclass or a NamedTuple, got {gains_cls!r}")


def _is_float_field(tp, default) -> bool:
    return tp is float or (tp is Any and isinstance(default, float))


class Controller:
    """A state-feedback controller: ``law(gains, state, x, Ts)`` returns u (N).

    An instance is one run's controller: ``surface`` (σ and u_eq are logged
    for every law, for comparison), ``Ts`` the control period (s),
    ``gains`` an instance of :attr:`Gains` (default: its defaults), or
    keyword overrides of single gains; ``u_limit`` the actuator limit (N);
    ``model`` the design model (for laws with a design step).
    After each :meth:`update`, :attr:`diag` holds [u, u_eq, u_sw, σ].
    """

    name: ClassVar[str] = ""
    sliding: ClassVar[bool] = False
    Gains: ClassVar[Any] = None
    initial_state: ClassVar[Any] = ()
    state_names: ClassVar[tuple] = ()
    law_fields: ClassVar[Optional[tuple]] = None
    plant_gains: ClassVar[dict] = {}

    @staticmethod
    def law(gains, state, x, Ts):  # pragma: no cover - the contract's signature
        raise NotImplementedError("a controller class defines a static law")

    # --- class-level contract helpers -------------------------------------------------
    @classmethod
    def fields(cls) -> list[tuple[str, Any, Any]]:
        """(name, type, default) of the gains."""
        if cls.Gains is None:
            raise TypeError(f"{cls.__qualname__}: a controller declares its Gains")
        return gain_fields(cls.Gains)

    @classmethod
    def check(cls, gains) -> None:
        """Refuse bad gains (ValueError "field: what is wrong"); the class's hook,
        called after every float gain has been checked to be a finite number."""

    @classmethod
    def check_all(cls, gains) -> None:
        """Every float gain a finite number, then the class's own :meth:`check`."""
        for name, tp, default in cls.fields():
            value = getattr(gains, name)
            if _is_float_field(tp, default) and not (isinstance(value, (int, float))
                                                     and not isinstance(value, bool)
                                                     and math.isfinite(value)):
                raise ValueError(f"{name}: must be a finite number, got {value!r}")
        cls.check(gains)

    @classmethod
    def law_field_names(cls) -> tuple:
        """The fields of the gains tuple the law receives."""
        if cls.law_fields is not None:
            return tuple(cls.law_fields)
        return tuple(n for n, tp, d in cls.fields() if _is_float_field(tp, d))

    @classmethod
    def law_gains(cls, gains, model, Ts: float) -> dict:
        """The law's gains from the configured ones (default: the float fields)."""
        return {name: float(getattr(gains, name)) for name in cls.law_field_names()}

    @classmethod
    def make_gains(cls, **values):
        """A :attr:`Gains` instance: the defaults, with ``values`` replacing some."""
        known = {n for n, _, _ in cls.fields()}
        for key in values:
            if key not in known:
                raise ValueError(f"{key}: not a gain of {cls.name or cls.__name__} "
                                 f"(it has {sorted(known)})")
        return cls.Gains(**values)

    @classmethod
    def kernels(cls):
        """This law's compiled (or interpreted) kernels (:mod:`cpsmc.numerics.lawkernels`)."""
        from cpsmc.numerics import lawkernels
        return lawkernels.kernels_for(cls, cls.law_field_names(), cls.state_size())

    @classmethod
    def state_size(cls) -> int:
        return len(cls.first_state(cls.Gains()))

    @classmethod
    def first_state(cls, gains) -> tuple:
        init = cls.initial_state
        if callable(init):
            init = init(gains)
        return tuple(float(v) for v in init)

    @classmethod
    def state_labels(cls) -> tuple:
        n = cls.state_size()
        names = tuple(cls.state_names)
        return names if len(names) == n else tuple(f"s{i}" for i in range(n))

    @classmethod
    def compiled(cls) -> bool:
        """True when the law is numba-compiled (every engine can run it)."""
        from cpsmc.numerics.lawkernels import _raw_law, is_compiled

        return is_compiled(_raw_law(cls))

    # --- one run's controller -----------------------------------------------------------
    def __init__(self, surface: SlidingSurface, Ts: float, gains=None, u_limit: float = math.inf,
                 model=None, **overrides):
        positive("Ts", Ts)
        if not u_limit > 0:
            raise ValueError(f"u_limit: must be > 0, got {u_limit!r}")
        if gains is None:
            gains = self.make_gains(**overrides)
        elif overrides:
            gains = dataclasses.replace(gains, **overrides) if dataclasses.is_dataclass(gains) \
                else gains._replace(**overrides)
        self.check_all(gains)
        self.config_gains = gains
        self.surface = surface
        self.Ts = float(Ts)
        self.u_limit = float(u_limit)
        k = self.kernels()
        self._kernels = k
        values = self.law_gains(gains, model, self.Ts)
        self.law_gains_tuple = k.LawGains(**values)
        self.gains = np.array([values[f] for f in k.LawGains._fields], dtype=np.float64)
        self._initial_state = np.array(self.first_state(gains), dtype=np.float64)
        self.state = self._initial_state.copy()
        self.diag = np.zeros(kernels.N_DIAG)

    def reset(self) -> None:
        """Back to the initial controller state."""
        self.state[:] = self._initial_state
        self.diag[:] = 0.0

    def update(self, x: np.ndarray) -> float:
        """One control period from state estimate ``x``: the force u (N), unsaturated.
        Saturation and bookkeeping are the loop's job (:func:`kernels.saturate_and_record`)."""
        return float(self._kernels.control_step(self.gains, self.state, self.surface.S,
                                                self.surface.Keq, self.surface.inv_b,
                                                np.asarray(x, dtype=np.float64), self.Ts, self.diag))

    def describe(self) -> dict:
        """Name, gains (as configured), surface and Ts: ``controller=<name>`` with
        these gains as overrides builds this controller again."""
        gains = {n: _plain(getattr(self.config_gains, n)) for n, _, _ in self.fields()}
        return {"name": self.name, "gains": gains, "c": list(self.surface.c), "Ts": self.Ts}


class SlidingModeController(Controller):
    """A sliding-mode controller: ``law(gains, state, sigma, Ts)`` returns the
    switching term u_sw (m/s²); cpsmc adds u_eq and scales by 1/b_σ."""

    sliding: ClassVar[bool] = True

    @staticmethod
    def law(gains, state, sigma, Ts):  # pragma: no cover - the contract's signature
        raise NotImplementedError("a controller class defines a static law")


def _plain(value):
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value
