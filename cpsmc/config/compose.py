"""Structured config schemas (Hydra ConfigStore) and a compose helper.

Every config group option in ``conf/`` starts from one of these dataclasses,
so an unknown key or a value of the wrong type fails at composition, before
anything runs. Physical checks (masses > 0, Ts a multiple of dt, a Hurwitz
surface...) happen in :func:`cpsmc.config.build.build`, also before anything runs.

Top-level keys: ``duration`` (s), ``seed``, ``x0`` ([θ0 rad, θ̇0 rad/s,
y0 m, ẏ0 m/s]), ``engine`` (auto|fused|loop), and the groups ``plant``,
``controller``, ``scenario``, ``hal``; ``metrics`` and ``log`` settings.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import pkgutil
import sys
import warnings
from typing import Any, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

from cpsmc.common.errors import ConfigError, first_line
from cpsmc.common.resources import PACKAGE, conf_dir
from cpsmc.core.scenarios import ForcePulse, MassChange
from cpsmc.hal.realtime import RealtimeOptions
from cpsmc.hal.sensors import SensorSpec
from cpsmc.io.rundir import fit_name

# ${cpsmc.fit:...} keeps a directory name within the file system's limit
# (conf/config.yaml: sweep job directories); resolved in every process that
# imports the schemas, launchers' workers included.
OmegaConf.register_new_resolver("cpsmc.fit", fit_name, replace=True)


def faults_for(hal: str, faults: str) -> str:
    """``experiment=faults``: the sweep's faults on this HAL; frame-level
    faults (drop, duplicate, reorder, corrupt) only where the backend is
    reached over a link of frames (its ``link_faults``)."""
    from cpsmc.hal import CARTS
    from cpsmc.hal.faults import FaultSpec

    if CARTS.get(hal).link_faults:
        return faults
    keep = [f for f in faults.split(",") if not f.startswith(FaultSpec.CAN_ONLY)]
    return ",".join(keep)


OmegaConf.register_new_resolver("cpsmc.faults_for", faults_for, replace=True)
from cpsmc.common.schema import schema_from
from cpsmc.config.composition_memo import CompositionMemo


# --- plant -------------------------------------------------------------------
def plant_schemas() -> dict:
    """plant backend → its schema, from the plant registry."""
    from cpsmc.plants import PLANTS

    return {name: cls.Config for name, cls in PLANTS.items()}


# --- controllers ---------------------------------------------------------------
@dataclasses.dataclass
class ControllerConfig:
    """Shared by every controller.

    Ts: control period (s), a whole multiple of plant.dt (= dt: continuous).
    Surface, first match wins: ``c`` [c1, c2, c3] given explicitly; ``poles``
    (three sliding poles, complex ones as strings "-3+12j", conjugates both
    given) designed on the design model; ``surface: preset`` takes the paper's
    surface for this plant (``paper_c``, set by the gains files) and, on an
    upright model, carries it over with the same sliding poles;
    ``surface: as_printed`` takes ``paper_c`` unchanged.
    allow_unstable_surface: run a non-Hurwitz surface anyway (to show it fail).
    u_limit: actuator force limit (N).
    """

    name: str = MISSING
    Ts: float = "${plant.dt}"  # type: ignore[assignment]
    c: Optional[List[float]] = None
    poles: Optional[List[str]] = None
    surface: str = "preset"
    paper_c: List[float] = dataclasses.field(default_factory=lambda: [1.0, 3.2, 8.2])
    allow_unstable_surface: bool = False
    u_limit: float = math.inf


# --- scenarios -----------------------------------------------------------------
@dataclasses.dataclass
class NominalScenarioConfig:
    """No event of its own. events: extra plant events, each a dict with a
    registered ``kind`` (cpsmc.core.scenarios.EVENTS: mass_change, force_pulse, ...)
    and that event's fields; every scenario takes them."""

    name: str = "nominal"
    events: List[Any] = dataclasses.field(default_factory=list)


_EVENTS_FIELD = ("events", List[Any], dataclasses.field(default_factory=list))

UncertaintyScenarioConfig = schema_from(
    MassChange, "UncertaintyScenarioConfig",
    """The mass_change event (cpsmc.core.scenarios.MassChange): masses (both |
    pendulum | cart) x factor from start_s (s); plus extra events.""", __name__,
    extra=[("name", str, dataclasses.field(default="uncertainty")), _EVENTS_FIELD])

DisturbanceScenarioConfig = schema_from(
    ForcePulse, "DisturbanceScenarioConfig",
    """The force_pulse event (cpsmc.core.scenarios.ForcePulse): amplitude_N (N) on
    the cart for duration_s (s) from start_s (s); plus extra events.""", __name__,
    extra=[("name", str, dataclasses.field(default="disturbance")), _EVENTS_FIELD])


# --- HAL -----------------------------------------------------------------------------
SensorConfig = schema_from(
    SensorSpec, "SensorConfig",
    """Realistic sensors (cpsmc.hal.sensors.SensorSpec): encoder cpr and wheel
    radius (m); IMU mount (m from the pivot), gyro and accelerometer noise
    (std per sample) and bias, sample rate (Hz), latency (s).""", __name__)


RealtimeConfig = schema_from(
    RealtimeOptions, "RealtimeConfig",
    """Real-time options of a wall-clock loop (cpsmc.hal.realtime), each refused
    in one line where the OS does not permit it: priority: SCHED_FIFO
    priority 1..99 (null: the normal scheduler); cpu: pin the loop's process
    to this CPU (null: any); lock_memory: mlockall (no page faults).""", __name__)


@dataclasses.dataclass
class FaultConfig:
    """An injected fault (cpsmc.hal.faults): kind, severity (a probability or a
    latency in s, by kind), start_s (s after the loop starts)."""

    kind: str = "none"
    severity: float = 0.0
    start_s: float = 1.0


@dataclasses.dataclass
class CartConfig:
    """What every cart backend's schema has (``hal=<name>``): sensor: the
    encoder and IMU the loop's estimator assumes; sensor_timeout_periods: the
    stale-sensor limit (unanswered periods); fault: an injected fault;
    realtime: the wall-clock loop's real-time options."""

    name: str = MISSING
    sensor: SensorConfig = dataclasses.field(default_factory=SensorConfig)
    sensor_timeout_periods: float = 2.0
    fault: FaultConfig = dataclasses.field(default_factory=FaultConfig)
    realtime: RealtimeConfig = dataclasses.field(default_factory=RealtimeConfig)


@dataclasses.dataclass
class SimHalConfig(CartConfig):
    """Simulated hardware (cpsmc.hal.sim.SimCart). sensors: ideal (the true
    state passes through) | realistic (the controller sees the estimate from
    encoder and IMU); clock: sim (as fast as the machine goes) | wall (the
    simulated cart in real time: a dry run of a hardware session);
    latency_periods: transport latency of every command (control periods);
    lag_s: first-order actuator lag, the force's time constant (s; 0: none);
    watchdog_s: the motor driver's watchdog (s; null: 5 periods, at least
    50 ms); sensor_timeout_periods: the controller's stale-sensor limit
    (unanswered periods); fault: an injected fault (cpsmc.hal.faults)."""

    name: str = "sim"
    sensors: str = "ideal"
    clock: str = "sim"
    latency_periods: int = 0
    lag_s: float = 0.0
    watchdog_s: Optional[float] = None


@dataclasses.dataclass
class CanBusConfig:
    """python-can bus: interface (virtual | remote | socketcan | serial | ...),
    channel, bitrate (bit/s, for interfaces that take one)."""

    interface: str = "virtual"
    channel: str = "cpsmc"
    bitrate: int = 500000


@dataclasses.dataclass
class CanHalConfig(CartConfig):
    """The HAL over CAN (hil/cart.dbc). virtual_cart: start the run's own
    virtual cart (the default on the virtual interface); virtual_cart_process:
    run it in a process of its own on a private unix_datagram channel (true),
    or as a thread of the controller's on python-can's virtual bus (false:
    one interpreter lock for both; cpsmc.hal.can.cart_host); sensors: the
    virtual cart's sensors (ideal | realistic); watchdog_s: the cart's motor
    watchdog (s); track_limit_m: the cart's emergency-stop
    position (m); sensor_timeout_periods: the controller's stale-sensor limit
    (control periods); sync_wait: how long the controller waits for sensor
    frames after Sync (fraction of a period); busy_wait: the controller spins
    through each period instead of sleeping (one core at 100 %; needs the cart
    in another process); connect_timeout_s: how long bring-up waits for the
    cart's heartbeat, its session answer and its answer to the first Sync
    (s); dbc: the CAN database file; session_reset: a new session asks a
    virtual cart to return to x0 (a real cart ignores it)."""

    name: str = "can"
    can: CanBusConfig = dataclasses.field(default_factory=CanBusConfig)
    virtual_cart: bool = True
    virtual_cart_process: bool = True
    sensors: str = "realistic"
    watchdog_s: float = 0.05
    track_limit_m: float = 2.0
    sync_wait: float = 0.5
    busy_wait: bool = False
    connect_timeout_s: float = 10.0
    dbc: Optional[str] = None
    session_reset: bool = True


# --- run-wide settings ------------------------------------------------------------------
@dataclasses.dataclass
class MetricsConfig:
    """settle_band: |θ| band of the settling time (rad); theta_limit: |θ| that
    counts as fallen (rad); y_limit: track half-length (m)."""

    settle_band: float = 0.005
    theta_limit: float = math.pi / 2
    y_limit: float = math.inf


@dataclasses.dataclass
class LogConfig:
    """rate_hz: logging rate (null: every control period), capped at
    max_rate_hz; segment_s: simulated time between flushes of run.mcap (s)."""

    rate_hz: Optional[float] = None
    max_rate_hz: float = 1000.0
    segment_s: float = 1.0


@dataclasses.dataclass
class LiveConfig:
    """The live view (cpsmc.io.live): ``live=true`` is short for live.enabled=true.
    host/port: where it listens; rate_hz: sim-time runs send at most this many
    messages per channel per simulated second; wait_for_client_s: wait this
    long for a viewer before the run starts; allow_remote: listen on an
    address other machines reach (the protocol has no authentication)."""

    enabled: bool = False
    host: str = "127.0.0.1"
    port: int = 8765
    rate_hz: float = 50.0
    wait_for_client_s: float = 0.0
    allow_remote: bool = False


@dataclasses.dataclass
class SweepConfig:
    """Content-addressed results (cpsmc.io.store): every finished job is filed
    under the hash of its resolved config and code version in ``store``
    (relative to the directory the command runs in); with ``reuse`` a job
    found there with a finished result is copied instead of run."""

    reuse: bool = False
    store: str = ".cpsmc/store"


@dataclasses.dataclass
class DistConfig:
    """A distribution: uniform (a..b), normal (mean a, std b) or fixed (a)."""

    dist: str = "fixed"
    a: float = 0.0
    b: float = 0.0


def _dist(dist: str, a: float, b: float = 0.0):
    return dataclasses.field(default_factory=lambda: DistConfig(dist, a, b))


@dataclasses.dataclass
class MonteCarloConfig:
    """Monte Carlo robustness (cpsmc.studies.montecarlo): n draws, every controller in
    ``controllers`` on the same draws. m_factor, M_factor, l_factor scale the
    true plant's masses and length; theta0 (rad) is the initial angle;
    disturbance_N a force pulse on the cart of disturbance_duration_s (s)
    from disturbance_start_s (s). shards: the draws split into that many jobs
    (``-m``), shard: this job's (the command line sets it)."""

    n: int = 1000
    controllers: List[str] = dataclasses.field(default_factory=lambda: ["fosmc", "sta", "asta"])
    m_factor: DistConfig = _dist("uniform", 0.5, 1.5)
    M_factor: DistConfig = _dist("uniform", 0.5, 1.5)
    l_factor: DistConfig = _dist("uniform", 0.8, 1.2)
    theta0: DistConfig = _dist("uniform", -0.3, 0.3)
    disturbance_N: DistConfig = _dist("normal", 0.0, 5.0)
    disturbance_start_s: float = 3.0
    disturbance_duration_s: float = 0.01
    shards: int = 1                 # jobs the draws are split into (-m: one job each)
    shard: Optional[int] = None     # this job's shard, 0..shards-1 (set by the sweep)


@dataclasses.dataclass
class ObjectiveConfig:
    """What a run returns to a sweeper (experiments/run.py's return value):
    ISE + energy_weight · energy_normalized when it stays up; otherwise
    fall_penalty · (2 − t_fall / duration), so an earlier fall scores worse."""

    energy_weight: float = 0.0
    fall_penalty: float = 1000.0


@dataclasses.dataclass
class Config:
    plant: Any = MISSING
    controller: Any = MISSING
    scenario: Any = MISSING
    hal: Any = MISSING
    duration: float = 10.0
    seed: int = 0
    x0: List[float] = dataclasses.field(default_factory=lambda: [0.1, 0.0, 0.0, 0.0])
    engine: str = "auto"
    experiment_name: Optional[str] = None
    metrics: MetricsConfig = dataclasses.field(default_factory=MetricsConfig)
    log: LogConfig = dataclasses.field(default_factory=LogConfig)
    live: LiveConfig = dataclasses.field(default_factory=LiveConfig)
    sweep: SweepConfig = dataclasses.field(default_factory=SweepConfig)
    montecarlo: Optional[MonteCarloConfig] = None
    objective: ObjectiveConfig = dataclasses.field(default_factory=ObjectiveConfig)


SCENARIO_SCHEMAS = {"nominal": NominalScenarioConfig, "uncertainty": UncertaintyScenarioConfig,
                    "disturbance": DisturbanceScenarioConfig}
HAL_SCHEMAS = {"sim": SimHalConfig, "can": CanHalConfig}

#: Keys every controller shares that a run sets for all of them (not gains).
SHARED_CONTROLLER_KEYS = tuple(f.name for f in dataclasses.fields(ControllerConfig) if f.name != "name")
_controller_schemas: dict[str, type] = {}


def controller_schema(name: str) -> type:
    """The Hydra schema of registered controller ``name``: the shared keys of
    ControllerConfig plus the fields of its ``Gains``, with their defaults."""
    from cpsmc.controllers import CONTROLLERS

    cls = CONTROLLERS.get(name)
    found = _controller_schemas.get(name)
    if found is not None and found.controller_class is cls:
        return found
    shared = {f.name for f in dataclasses.fields(ControllerConfig)}
    fields = [("name", str, dataclasses.field(default=name))]
    for field_name, tp, default in cls.fields():
        if field_name in shared:
            raise TypeError(f"{cls.__qualname__}.Gains.{field_name}: the name is taken by a key every "
                            f"controller shares ({', '.join(sorted(shared))})")
        if isinstance(default, (list, dict)):
            fields.append((field_name, tp, dataclasses.field(default_factory=lambda d=default: list(d)
                                                             if isinstance(d, list) else dict(d))))
        else:
            fields.append((field_name, tp, dataclasses.field(default=default)))
    schema = dataclasses.make_dataclass(f"{cls.__name__}Config", fields, bases=(ControllerConfig,))
    schema.__doc__ = f"controller={name}: {(cls.__doc__ or '').strip().splitlines()[0] if cls.__doc__ else ''}"
    schema.__module__ = __name__
    schema.__qualname__ = f"{CONTROLLER_SCHEMA_PREFIX}{name}"  # where pickle finds it (module __getattr__)
    schema.controller_class = cls
    _controller_schemas[name] = schema
    return schema


#: A controller's schema is ``cpsmc.config.compose.<prefix><name>`` to pickle (a
#: composed config refers to its classes by name, and a launcher that runs
#: jobs in other processes, joblib's or submitit's, pickles the configs).
CONTROLLER_SCHEMA_PREFIX = "ControllerSchema_"


def __getattr__(attr: str):
    """``cpsmc.config.compose.ControllerSchema_<name>``: registered controller ``name``'s schema."""
    if attr.startswith(CONTROLLER_SCHEMA_PREFIX):
        try:
            return controller_schema(attr[len(CONTROLLER_SCHEMA_PREFIX):])
        except Exception:  # not a registered controller
            pass
    raise AttributeError(f"module {__name__!r} has no attribute {attr!r}")


def cart_schemas() -> dict:
    """hal backend → its schema: the built-in ones (without importing python-can)
    and every registered third-party backend's ``Config``."""
    from cpsmc.hal import CARTS

    out = dict(HAL_SCHEMAS)
    for name in CARTS.names():
        if name not in out:
            try:
                out[name] = CARTS.get(name).Config
            except (ValueError, AttributeError) as exc:  # one broken plug-in never takes cpsmc down
                CARTS.broken.setdefault(name, first_line(exc))
                warnings.warn(f"cpsmc.carts: {name!r} skipped: {first_line(exc)}", stacklevel=2)
    return out


def store_cart(name: str, schema) -> None:
    """``hal=<name>``: the schema as ``hal/<name>_schema`` (a conf/hal/<name>.yaml
    extends it); with no such file, ``hal/<name>`` is the schema with the
    groups every cart has (``hal/fault=...``, ``hal/sensor=...``)."""
    cs = ConfigStore.instance()
    cs.store(group="hal", name=f"{name}_schema", node=schema)
    if not (conf_dir() / "hal" / f"{name}.yaml").exists():
        cs.store(group="hal", name=name, node={"defaults": [f"{name}_schema", {"/hal/sensor@sensor": "default"},
                                                             {"/hal/fault@fault": "none"}, "_self_"]})


def controller_config(name: str, backend: str, shared: dict) -> dict:
    """Controller ``name`` as ``controller=name`` composes it on plant ``backend``
    (schema + its default gains for that plant: ``conf/gains/<name>_<backend>.yaml``
    or the class's ``plant_gains``), with the ``shared`` keys of the current
    run. Works inside a running Hydra app, unlike compose."""
    from omegaconf import OmegaConf

    from cpsmc.controllers import CONTROLLERS

    if name not in CONTROLLERS:
        raise ValueError(f"must be one of {CONTROLLERS.names()}, got {name!r}")
    node = OmegaConf.structured(controller_schema(name))
    gains = conf_dir() / "gains" / f"{name}_{backend}.yaml"
    if gains.exists():
        node = OmegaConf.merge(node, OmegaConf.load(gains))
    elif backend in CONTROLLERS.get(name).plant_gains:
        node = OmegaConf.merge(node, CONTROLLERS.get(name).plant_gains[backend])
    node = OmegaConf.merge(node, {k: shared[k] for k in SHARED_CONTROLLER_KEYS if k in shared})
    return OmegaConf.to_container(node, resolve=True)


def store_controller(name: str, cls) -> None:
    """Put controller ``name`` into Hydra's ConfigStore: ``controller=<name>``
    with no YAML file (a tuned gains file extends it: ``defaults: [<name>]``;
    one entry per controller, so ``controller=glob(*)`` sweeps each law once),
    and the class's ``plant_gains`` as ``gains/<name>_<backend>``."""
    schema = controller_schema(name)
    cs = ConfigStore.instance()
    cs.store(group="controller", name=name, node=schema)
    for backend, values in (cls.plant_gains or {}).items():
        cs.store(group="gains", name=f"{name}_{backend}", node=dict(values))


#: Where the checkout keeps cpsmc's Hydra plug-in (``plugins/hydra_plugins/cpsmc_sweeper``).
_CHECKOUT_PLUGINS = PACKAGE.parent / "plugins"


def make_plugin_discoverable() -> None:
    """Let Hydra's plug-in scan find ``hydra_plugins.cpsmc_sweeper`` in an
    editable install. Hydra 1.3 finds plug-ins by listing the
    ``hydra_plugins`` namespace package (``pkgutil.walk_packages``); a PEP 660
    editable install (setuptools >= 64, ``pip install -e .``) makes the
    package importable through an import hook that cannot be listed (Hydra's
    issues 2359 and 3252; entry points arrive in Hydra 1.4). In a checkout the
    plug-in's folder, which holds nothing but ``hydra_plugins/``, then goes on
    ``sys.path``. An installed wheel has the package in site-packages, where
    the scan lists it, and nothing is changed."""
    try:
        import hydra_plugins
    except ImportError:
        hydra_plugins = None
    if hydra_plugins is not None and any(m.name == "cpsmc_sweeper" for m in pkgutil.iter_modules(hydra_plugins.__path__)):
        return
    if (_CHECKOUT_PLUGINS / "hydra_plugins" / "cpsmc_sweeper").is_dir() and str(_CHECKOUT_PLUGINS) not in sys.path:
        sys.path.append(str(_CHECKOUT_PLUGINS))
        importlib.invalidate_caches()


_stored: set = set()  # what register() has put into the ConfigStore in this process


def register() -> None:
    """Store the schemas; conf/ files extend them through their defaults lists.
    Cheap to call again: only what is new since the last call is stored
    (every compose calls this, and storing a node is not free)."""
    from cpsmc.controllers import CONTROLLERS

    make_plugin_discoverable()  # hydra/sweeper=cpsmc, the command line's default for -m
    cs = ConfigStore.instance()
    if "config_schema.yaml" not in cs.repo:  # a cleared store (tests) starts afresh
        _stored.clear()

    def once(key, fn):
        if key not in _stored:
            fn()
            _stored.add(key)

    once("config", lambda: cs.store(name="config_schema", node=Config))
    for name, node in plant_schemas().items():
        once(("plant", name), lambda n=name, c=node: cs.store(group="plant", name=f"{n}_schema", node=c))
    for name, cls in CONTROLLERS.items():
        once(("controller", name, cls), lambda n=name, c=cls: store_controller(n, c))
    for name, node in SCENARIO_SCHEMAS.items():
        once(("scenario", name), lambda n=name, c=node: cs.store(group="scenario", name=f"{n}_schema", node=c))
    for name, node in cart_schemas().items():
        once(("hal", name, node), lambda n=name, c=node: store_cart(n, c))


CONF_DIR = conf_dir()

#: This process's compositions, keyed by what they read (:mod:`.composition_memo`).
MEMO = CompositionMemo()


def compose(overrides: list[str] | tuple[str, ...] = ()):
    """The composed config for these overrides (a list of the command line's
    ``key=value`` strings, or one such string), as ``experiments/run.py`` sees
    it (without the ``hydra`` node). For tests, notebooks and scripts. A bad
    override raises :class:`ConfigError` with the command line's one line."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from cpsmc.config.explain import one_line

    register()
    if isinstance(overrides, str):
        overrides = [overrides]
    overrides = expand_shorthands(overrides)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        try:
            return MEMO.compose("config", overrides, lambda: hydra_compose(
                config_name="config", overrides=overrides, return_hydra_config=True))
        except AssertionError as exc:
            raise below_a_null(exc, overrides, lambda some: hydra_compose(config_name="config", overrides=some))
        except ConfigError:
            raise
        except Exception as exc:  # Hydra's several lines, as the command line says them
            raise ConfigError(one_line(exc)) from exc


def below_a_null(exc: BaseException, overrides: list[str], compose_fn) -> BaseException:
    """What to raise for ``exc``, a composition's failure: for OmegaConf's bare
    assertion about an override below a node that is null in the config
    (``montecarlo.n=5`` without ``experiment=montecarlo``), a ConfigError
    naming the key; ``exc`` itself for anything else. Composes once more,
    with ``compose_fn``, without the dotted value overrides, to find the
    null node."""
    from omegaconf import OmegaConf

    if not (isinstance(exc, AssertionError) and str(exc).startswith("Unexpected type")):
        return exc

    def dotted_value(override: str) -> bool:  # (``+a.b=1`` and ``++a.b=1`` too; ``~a.b`` deletes)
        key = override_key(override)
        return "." in key and not override.startswith("~") and not key.startswith("hydra.")

    try:
        cfg = compose_fn([o for o in overrides if not dotted_value(o)])
    except Exception:
        return exc
    absent = object()
    for override in filter(dotted_value, overrides):
        parts = override_key(override).split(".")
        for i in range(1, len(parts)):
            prefix = ".".join(parts[:i])
            node = OmegaConf.select(cfg, prefix, default=absent)
            if node is absent:
                break
            if node is None:
                setters = [f"experiment={p.stem}" for p in sorted((CONF_DIR / "experiment").glob("*.yaml"))
                           if parts[0] in (OmegaConf.load(p) or {})]
                hint = f" ({' or '.join(setters)} sets it)" if setters and i == 1 else ""
                return ConfigError(f"{'.'.join(parts)}: {prefix} is null in this config, so it has no "
                                   f"{parts[i]}{hint}")
    return exc


def override_key(override: str) -> str:
    """The key an override string sets: ``+a.b=1``, ``~a.b``, ``a/b=x`` → ``a.b``, ``a.b``, ``a/b``."""
    return override.lstrip("+~").partition("=")[0]


#: Overrides that are short for another key: ``live=true`` → ``live.enabled=true``.
SHORTHANDS = {"live": "live.enabled"}


def expand_shorthands(overrides) -> list[str]:
    """The overrides with every shorthand key (:data:`SHORTHANDS`) spelt out."""
    out = []
    for ov in overrides:
        key, eq, value = ov.partition("=")
        out.append(f"{SHORTHANDS[key]}={value}" if eq and key in SHORTHANDS else ov)
    return out
