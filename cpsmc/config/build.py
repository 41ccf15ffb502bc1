"""Config → experiment objects. Every physical check happens here, before a run.

:func:`build` turns a composed config (see :mod:`cpsmc.config.compose`) into
typed objects once (:func:`cpsmc.config.typed.typed_config`), then into an
:class:`Experiment`: the plant (true system, with the scenario), the
controller (on its own *copy* of the nominal parameters: the design model)
and the run settings. Any problem raises :class:`ConfigError` with a
one-line message that starts with the full config key. The ``build_*``
functions take the typed sections (``config.plant``, ``config.controller``...).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from typing import Any, Callable, Optional

import numpy as np

from cpsmc.common.checks import positive_setting as _positive
from cpsmc.common.checks import require as _require
from cpsmc.common.errors import ConfigError
from cpsmc.config.typed import to_dict, typed_config
from cpsmc.controllers import controller_class
from cpsmc.controllers.base import Controller
from cpsmc.core.metrics import log_chattering
from cpsmc.core.model import CONVENTIONS, CartPoleModel, CartPoleParams
from cpsmc.core.scenarios import Scenario, make_scenario
from cpsmc.core.surface import SlidingSurface, design_surface, map_surface, sliding_surface
from cpsmc.engine.closed_loop import MAX_STEPS, RunResult, RunSettings, log_channels, run_closed_loop
from cpsmc.hal import CARTS
from cpsmc.hal.faults import FaultSpec
from cpsmc.hal.sensors import SensorSpec
from cpsmc.numerics import kernels
from cpsmc.plants.base import Plant




@contextlib.contextmanager
def section(prefix: str):
    """Prefix the key of ValueErrors raised inside with ``prefix.``."""
    try:
        yield
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(f"{prefix}.{exc}") from None


@dataclasses.dataclass
class Experiment:
    """A built experiment, ready to run once.

    config: the run's typed config (:class:`cpsmc.config.compose.Config`);
    resolved: the same config as a plain, resolved mapping, a document for
    the user (:attr:`cpsmc.app.api.Result.config`, which ``Result.save``
    writes): no run code reads a setting from it."""

    config: Any
    resolved: dict
    design_model: CartPoleModel
    plant: Plant
    controller: Controller
    scenario: Scenario
    settings: RunSettings
    u_ref: float
    rng: np.random.Generator
    cart: Optional[Any] = None       # hal=sim: the cpsmc.hal.sim.SimCart (maybe wrapped in a fault)
    estimator: Optional[Any] = None  # realistic sensors: the cpsmc.hal.estimator.StateEstimator
    sensor_spec: Optional[SensorSpec] = None  # hal.sensor: the encoder and IMU the estimator assumes
    fault: Optional[FaultSpec] = None  # hal.fault: the run's injected fault
    #: experiment=montecarlo: name → typed controller section of each of
    #: montecarlo.controllers other than the run's own, as the job composes it
    #: (cpsmc.app.prepare.montecarlo_controllers); None: composed from cpsmc's conf/.
    montecarlo_controllers: Optional[dict] = None

    def cart_class(self) -> type:
        """The registered class of this run's cart (``hal=<name>``)."""
        return CARTS.get(self.config.hal.name)

    def never_happens(self) -> list[str]:
        """What the config schedules at or after the run's end (a scenario
        event, a Monte Carlo's force pulse, the injected fault), one line each
        naming its key: a run of ``duration=1 scenario=uncertainty`` is a
        nominal run. Times count in integration steps, as the schedule does."""
        dt, end = self.settings.dt, self.settings.duration_s

        def late(t: float) -> bool:
            return round(t / dt) >= round(end / dt)

        after = f"at or after the run's end (duration = {end:g} s), so it never happens"
        out = [f"scenario.events[{i}]: {event.describe()} starts {after}"
               for i, event in enumerate(self.scenario.events) if late(event.start_s)]
        pulse = self.config.montecarlo.disturbance_start_s if self.config.montecarlo is not None else None
        if pulse is not None and late(pulse):
            out.append(f"montecarlo.disturbance_start_s: the draws' force pulse at t = {pulse:g} s starts {after}")
        if self.fault is not None and self.fault.kind != "none" and late(self.fault.start_s):
            out.append(f"hal.fault.start_s: the {self.fault.kind} fault at t = {self.fault.start_s:g} s starts {after}")
        return out

    def run(self, sink=None, stop: Optional[Callable[[], bool]] = None,
            on_skip: Optional[Callable[[float, int], None]] = None, frame_log=None,
            writer_gate=None) -> RunResult:
        """Run once: a cart advanced with this process's plant (``hal=sim``) in
        the fused engine or the loop (:func:`cpsmc.engine.closed_loop.run_closed_loop`);
        any other in the session runner (:func:`cpsmc.engine.session.run_session`).
        ``sink`` takes the log rows; ``frame_log``/``writer_gate``: the recorder's,
        for a session."""
        if not self.cart_class().lockstep:
            from cpsmc.engine.session import run_session

            session = run_session(self, sink=sink, stop=stop, on_skip=on_skip, frame_log=frame_log,
                                  writer_gate=writer_gate)
            result = session.loop
            return RunResult(result.status_code, {**self.labels(), **session.metrics}, result.log, 0, loop=result)
        from cpsmc.hal.base import Clock, SimClock

        from cpsmc.hal.realtime import realtime

        hal = self.config.hal
        wall = getattr(hal, "clock", "sim") == "wall"
        clock = Clock() if wall else SimClock()
        with realtime(hal.realtime if wall else None) as applied:
            result = run_closed_loop(self.plant, self.controller, self.settings, self.u_ref,
                                     sink=sink, engine=self.config.engine, stop=stop,
                                     cart=self.cart, estimator=self.estimator, clock=clock,
                                     loop_options={"sensor_timeout_periods": hal.sensor_timeout_periods},
                                     on_skip=on_skip)
        result.metrics = {**self.labels(), **result.metrics,
                          **log_chattering(result.log, result.metrics["status"])}
        if self.fault.kind != "none" and result.loop is not None:
            from cpsmc.engine.outcomes import sim_fault_outcome

            result.metrics["fault"] = sim_fault_outcome(self.fault, result.loop, self.cart)
        if result.loop is not None and wall:
            result.metrics["loop"] = {**result.loop.loop, "realtime": applied}
        return result

    def log_channels(self) -> list:
        """The extra MCAP channels of this run (plant and sensors). A run on a
        cart other than the simulated one logs what the controller sees (the
        estimate, the readings; on CAN also the frames), not a plant's columns."""
        from cpsmc.engine.control_loop import EstimateLog

        first = kernels.N_LOG + self.controller.state_size()
        if not self.cart_class().lockstep:  # the estimate and the readings, as the loop logs them
            return log_channels([EstimateLog], first=first)
        estimate = EstimateLog(self.estimator) if self.estimator is not None else None
        return log_channels([self.plant, estimate], first=first)

    def state_fields(self) -> list[tuple[str, str]]:
        """The controller's own state, logged on /controller/control (name, description)."""
        return [(name, f"controller state {name}") for name in self.controller.state_labels()]

    def labels(self) -> dict:
        """What identifies the run in tables: controller, scenario, plant, model."""
        return {
            "controller": self.config.controller.name,
            "scenario": self.config.scenario.name,
            "plant": self.config.plant.backend,
            "model": self.design_model.convention,
            "c": list(self.controller.surface.c),
            "sliding_poles": [str(complex(p)) for p in self.controller.surface.poles],
        }


def reference_force(design: CartPoleModel) -> float:
    """u_ref (N) of ``energy_normalized``: M_design · g, the force that
    accelerates the design cart at 1 g (cpsmc.core.metrics)."""
    return design.params.M * design.params.g


def build_params(plant_cfg) -> CartPoleParams:
    """The plant's nominal physical parameters (m, M, l, g, frictions) of
    ``plant_cfg`` (the typed ``config.plant``)."""
    with section("plant"):
        return CartPoleParams(m=plant_cfg.m, M=plant_cfg.M, l=plant_cfg.l, g=plant_cfg.g,
                              b_cart=plant_cfg.b_cart, b_pivot=plant_cfg.b_pivot)


def plant_class(plant_cfg):
    """The registered plant class of ``plant.backend``."""
    from cpsmc.plants import PLANTS

    try:
        return PLANTS.get(plant_cfg.backend)
    except ValueError:
        raise ConfigError(f"plant.backend: must be one of {PLANTS.names()}, got {plant_cfg.backend!r}") from None


def build_design_model(plant_cfg) -> CartPoleModel:
    """The controller's design model: a copy of the plant's nominal parameters,
    as the plant's designer would write them down (``design_params``)."""
    _require("plant.model", plant_cfg.model in CONVENTIONS, f"one of {list(CONVENTIONS)}", plant_cfg.model)
    params = build_params(plant_cfg)
    cls = plant_class(plant_cfg)
    if hasattr(cls, "design_params"):
        with section("plant"):
            params = cls.design_params(plant_cfg, params)
    return CartPoleModel(params, plant_cfg.model)


def resolve_surface_c(ccfg, design: CartPoleModel) -> np.ndarray:
    """The surface c that ``ccfg`` (the typed ``config.controller``) asks for
    (see ControllerConfig)."""
    if ccfg.c is not None:
        return np.asarray(ccfg.c, dtype=float)
    if ccfg.poles is not None:
        try:
            poles = [complex(str(p).replace(" ", "")) for p in ccfg.poles]
        except ValueError:
            raise ConfigError(f"controller.poles: not numbers: {ccfg.poles}") from None
        with section("controller"):
            try:
                return design_surface(design, poles)
            except np.linalg.LinAlgError:
                raise ValueError("poles: no surface places these poles on this model") from None
    _require("controller.surface", ccfg.surface in ("preset", "as_printed"), "preset or as_printed",
             ccfg.surface)
    paper_c = np.asarray(ccfg.paper_c, dtype=float)
    if ccfg.surface == "as_printed" or design.convention == "paper":
        return paper_c
    # The paper's surfaces were tuned on the printed (hanging) model; carry
    # them to this model with the same sliding poles (docs/paper.md §3).
    printed = CartPoleModel(design.params, "paper")
    return map_surface(paper_c, printed, design)


def build_surface(ccfg, design: CartPoleModel) -> SlidingSurface:
    c = resolve_surface_c(ccfg, design)
    with section("controller"):
        return sliding_surface(design, c, allow_unstable=bool(ccfg.allow_unstable_surface))


def build_controller(ccfg, design: CartPoleModel, Ts: float) -> Controller:
    """The registered controller ``ccfg.name`` with the configured gains
    (``ccfg``: a typed controller section, :func:`cpsmc.config.compose.controller_schema`)."""
    surface = build_surface(ccfg, design)
    try:
        cls = controller_class(ccfg.name)
    except ValueError as exc:
        raise ConfigError(f"controller.{exc}") from None
    gains = {name: getattr(ccfg, name) for name, _, _ in cls.fields() if hasattr(ccfg, name)}
    with section("controller"):
        return cls(surface, Ts, u_limit=ccfg.u_limit, model=design, **gains)


def build_scenario(scfg) -> Scenario:
    """The scenario of ``scfg`` (the typed ``config.scenario``) with its events."""
    fields = {k: v for k, v in dataclasses.asdict(scfg).items() if k not in ("name", "events")}
    with section("scenario"):
        return make_scenario(scfg.name, events=_events(list(scfg.events or [])), **fields)


def _events(specs: list) -> tuple:
    from cpsmc.core.scenarios import make_event

    out = []
    for i, spec in enumerate(specs):
        if not isinstance(spec, dict):
            raise ValueError(f"events[{i}]: must be a mapping with a kind, got {spec!r}")
        try:
            out.append(make_event(spec))
        except ValueError as exc:
            raise ValueError(f"events[{i}].{exc}") from None
    return tuple(out)


def build_settings(config) -> RunSettings:
    """The run's settings (steps, periods, limits, logging) of the typed ``config``."""
    dt = _positive("plant.dt", config.plant.dt)
    Ts = _positive("controller.Ts", config.controller.Ts)
    duration = _positive("duration", config.duration)
    _require("plant.dt", duration / dt <= MAX_STEPS,
             f"a step that gives at most {MAX_STEPS:.0e} steps in duration = {duration:g} s", dt)
    ratio = Ts / dt
    _require("controller.Ts", ratio >= 1 - 1e-9 and abs(ratio - round(ratio)) <= 1e-9 * ratio,
             f"a whole multiple of plant.dt = {dt:g} s", Ts)
    # A run is a whole number of control periods, at least one: nothing is
    # rounded silently (Ts = 15 s would otherwise run 15 s for duration = 10).
    periods = duration / Ts
    _require("duration", periods >= 1 - 1e-9, f"at least one control period (controller.Ts = {Ts:g} s)",
             duration)
    _require("duration", abs(periods - round(periods)) <= 1e-6 * periods,
             f"a whole number of control periods of controller.Ts = {Ts:g} s ({periods:.6g} periods)",
             duration)
    metrics, log = config.metrics, config.log
    for key in ("settle_band", "theta_limit"):
        _positive(f"metrics.{key}", getattr(metrics, key))
    _require("metrics.y_limit", metrics.y_limit > 0, "> 0", metrics.y_limit)
    max_rate = _positive("log.max_rate_hz", log.max_rate_hz)
    rate = 1.0 / Ts if log.rate_hz is None else _positive("log.rate_hz", log.rate_hz)
    segment = _positive("log.segment_s", log.segment_s)
    return RunSettings(duration_s=duration, dt=dt, Ts=Ts, log_dt=1.0 / min(rate, max_rate),
                       theta_limit=metrics.theta_limit, y_limit=metrics.y_limit,
                       settle_band=metrics.settle_band, segment_s=segment)


def build_x0(config) -> np.ndarray:
    x0 = config.x0
    _require("x0", len(x0) == 4 and all(math.isfinite(v) for v in x0),
             "four finite numbers [theta, dtheta, y, dy]", x0)
    return np.asarray(x0, dtype=float)


def build_plant(plant_cfg, design: CartPoleModel, scenario: Scenario, x0: np.ndarray) -> Plant:
    """The true plant of ``plant_cfg`` (the typed ``config.plant``), from its
    registered class's ``from_config``."""
    with section("plant"):
        return plant_class(plant_cfg).from_config(plant_cfg, design, scenario, x0)


def build_sensor_spec(hal) -> SensorSpec:
    """``hal.sensor``: the encoder and IMU (checked even when a run does not use them)."""
    with section("hal.sensor"):
        return SensorSpec(**dataclasses.asdict(hal.sensor))


def build_fault_spec(hal) -> FaultSpec:
    """``hal.fault``: the run's injected fault."""
    with section("hal.fault"):
        return FaultSpec(**dataclasses.asdict(hal.fault))


def build_sim_cart(config, plant: Plant, design: CartPoleModel, settings: RunSettings,
                   rng: np.random.Generator, spec: SensorSpec, fault: FaultSpec):
    """hal=sim: (the simulated cart, wrapped in its fault if any; the estimator
    for realistic sensors or None)."""
    from cpsmc.hal.faults import FaultyCart
    from cpsmc.hal.estimator import StateEstimator
    from cpsmc.hal.sensors import SimSensors
    from cpsmc.hal.sim import SimCart

    hal = config.hal
    if not CARTS.get(hal.name).lockstep:  # a cart the session runner opens itself
        return None, None
    _require("hal.clock", hal.clock in ("sim", "wall"), "sim or wall", hal.clock)
    latency = hal.latency_periods
    _require("hal.latency_periods", isinstance(latency, int) and latency >= 0, "an integer >= 0", latency)
    lag = hal.lag_s
    _require("hal.lag_s", isinstance(lag, (int, float)) and math.isfinite(lag) and lag >= 0,
             "a time constant >= 0 (s)", lag)
    _require("hal.lag_s", lag == 0 or getattr(plant, "drivetrain_kind", "force") == "force",
             "0 with the rigid-body cart's motors (their electrical and mechanical dynamics are the lag)", lag)
    if hal.watchdog_s is not None:
        _positive("hal.watchdog_s", hal.watchdog_s)
    _positive("hal.sensor_timeout_periods", hal.sensor_timeout_periods)
    from cpsmc.hal import realtime
    rt = dataclasses.asdict(hal.realtime)
    if hal.clock == "sim":
        asked = [k for k, v in rt.items() if v not in (None, False)]
        _require(f"hal.realtime.{asked[0]}" if asked else "hal.realtime", not asked,
                 "unset with hal.clock=sim (real-time options are for the wall clock)", rt.get(asked[0]) if asked else None)
    realtime.check(hal.realtime)
    _require("hal.fault.kind", fault.kind not in FaultSpec.CAN_ONLY,
             f"a fault of the cart, not of a CAN link ({', '.join(FaultSpec.CAN_ONLY)} need hal=can)",
             fault.kind)
    estimator, sensors = None, None
    if hal.sensors == "realistic":
        sensors = SimSensors(plant, spec, rng, design.params.g, realistic=True)
        estimator = StateEstimator(spec, settings.Ts, design.params.g)
    cart = SimCart(plant, settings, sensors, watchdog_s=hal.watchdog_s, latency_periods=latency,
                   lag_s=float(lag))
    if fault.kind != "none":
        cart = FaultyCart(cart, fault)
    return cart, estimator


def build(cfg, controllers: Optional[dict] = None) -> Experiment:
    """Build (and so validate) everything a run needs from a composed config
    (a DictConfig, the plain dict of a saved one, or the typed config
    :func:`cpsmc.config.typed.typed_config` made of either). controllers: for
    experiment=montecarlo, name → typed controller section of each other
    controller (:attr:`Experiment.montecarlo_controllers`,
    :func:`cpsmc.app.prepare.montecarlo_controllers`)."""
    config = typed_config(cfg)  # (a typed config as it is; Hydra's node left out)
    resolved = to_dict(config)
    if config.live is not None:
        from cpsmc.io.live import check as check_live

        check_live(config.live)
        _require("live", not (config.live.enabled and config.montecarlo is not None),
                 "off for experiment=montecarlo (its lanes write no run log to serve)", "true")
    _require("engine", config.engine in ("auto", "fused", "loop"), "auto, fused or loop", config.engine)
    hal = config.hal
    if hasattr(hal, "sensors"):
        _require("hal.sensors", hal.sensors in ("ideal", "realistic"), "ideal or realistic", hal.sensors)
    settings = build_settings(config)
    for key, value in dataclasses.asdict(config.objective).items():  # what a sweeper minimises: a fall must cost
        _require(f"objective.{key}", isinstance(value, (int, float)) and not isinstance(value, bool)
                 and math.isfinite(value) and value >= 0, "a finite number >= 0", value)
    sensor_spec, fault = build_sensor_spec(hal), build_fault_spec(hal)
    CARTS.get(hal.name).check_config(config, settings.Ts)  # what the backend itself refuses
    design = build_design_model(config.plant)
    scenario = build_scenario(config.scenario)
    controller = build_controller(config.controller, design, settings.Ts)
    x0 = build_x0(config)
    plant = build_plant(config.plant, design, scenario, x0)
    seed = config.seed
    _require("seed", isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed < 2**63,
             "an integer from 0 to 2**63 - 1", seed)
    rng = np.random.default_rng(seed)
    cart, estimator = build_sim_cart(config, plant, design, settings, rng, sensor_spec, fault)
    if config.engine == "fused" and CARTS.get(hal.name).lockstep:
        from cpsmc.engine.closed_loop import fused_refusal

        refusal = fused_refusal(plant, controller, cart, estimator, hal.clock)
        if refusal is not None:
            raise ConfigError(f"engine: fused is not possible here: {refusal}")
    return Experiment(config, resolved, design, plant, controller, scenario, settings,
                      u_ref=reference_force(design), rng=rng, cart=cart, estimator=estimator,
                      sensor_spec=sensor_spec, fault=fault,
                      montecarlo_controllers=controllers)
