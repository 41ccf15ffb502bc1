"""The Python API: run an experiment as the command line does, from a notebook.

    >>> import cpsmc
    >>> r = cpsmc.run(controller="asta", scenario="uncertainty", duration=4.0)
    >>> r.metrics["controller"], r.metrics["scenario"], r.metrics["status"]
    ('asta', 'uncertainty', 'ok')
    >>> sorted(r.trajectory)[:4]
    ['alpha', 'beta', 'dtheta', 'dy']
    >>> r.config["plant"]["model"]
    'paper'

Overrides are the CLI's: keyword arguments (``duration=2.0``), or dotted keys
through a dict or a list (``cpsmc.run("sta", overrides=["plant.model=upright"])``).
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Iterable, Optional

import numpy as np

from cpsmc.common.errors import ConfigError
from cpsmc.numerics import kernels

BASE_COLUMNS = kernels.LOG_COLUMNS


class Trajectory(Mapping):
    """A run's log as named columns (numpy arrays): ``t`` (s), the state
    ``theta, dtheta, y, dy``, the control ``u, u_eq, u_sw, sigma, f_ext,
    u_avg``, the controller's state by name, and any plant or sensor columns
    (``V_front``, ...; ``estimate.theta`` where a name is taken). ``to_pandas()`` gives a DataFrame indexed by t."""

    def __init__(self, rows: np.ndarray, names: list[str]):
        if rows.shape[1] != len(names):
            raise ValueError(f"trajectory: {rows.shape[1]} columns for {len(names)} names")
        self._rows, self._names = rows, list(names)
        self._index = {n: i for i, n in enumerate(self._names)}

    def __getitem__(self, name: str) -> np.ndarray:
        return self._rows[:, self._index[name]]

    def __iter__(self):
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    @property
    def rows(self) -> np.ndarray:
        """The raw log rows, one column per name."""
        return self._rows

    def to_pandas(self):
        """The columns as a pandas DataFrame indexed by t (s); needs pandas."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("to_pandas needs pandas: pip install pandas") from None
        frame = pd.DataFrame(self._rows, columns=self._names)
        return frame.set_index("t")

    def __repr__(self) -> str:
        return f"Trajectory({len(self._rows)} rows: {', '.join(self._names)})"


@dataclasses.dataclass
class Result:
    """One run: ``metrics`` (the metrics.json dict), ``trajectory`` (named
    columns), ``config`` (the resolved config dict). ``save(dir)`` writes a
    run directory as the command line does: ``run.mcap`` (its trajectory; a
    CAN run's bus frames are recorded by the command line only),
    ``metrics.json`` and ``.hydra/config.yaml``, which
    :func:`load_sweep` reads."""

    metrics: dict
    trajectory: Trajectory
    config: dict
    _experiment: object = dataclasses.field(default=None, repr=False)
    _overrides: list = dataclasses.field(default_factory=list, repr=False)

    def save(self, directory, overwrite: bool = False) -> Path:
        """Write ``run.mcap``, ``metrics.json`` and ``.hydra/config.yaml`` (the
        resolved config, with ``.hydra/overrides.yaml``) into ``directory``
        (created); returns it. A directory that holds a finished run is
        refused unless ``overwrite`` (as the command line refuses it); then
        what described the old run (its ``.hydra/hydra.yaml`` too) goes."""
        from omegaconf import OmegaConf

        from cpsmc.io.rundir import claimed
        from cpsmc.app.runner import LOG_FILE, METRICS_FILE, open_recorder, write_json_atomic

        out = Path(directory)
        if self._experiment is None:
            raise ValueError("save: this result has no experiment to describe its log")
        # The run-directory lock, as the command line takes it: a second save
        # (or a run) into the same directory at the same time is refused.
        with claimed(out, "save", refuse_finished=False):
            if (out / METRICS_FILE).exists() and not overwrite:
                raise FileExistsError(f"save: {out} already holds a finished run ({METRICS_FILE}); "
                                      "pass overwrite=True or choose another directory")
            config_yaml = OmegaConf.to_yaml(OmegaConf.create(self.config))
            # The old run's metrics go first: a save that fails in the log leaves no
            # metrics.json beside a log they do not describe.
            (out / METRICS_FILE).unlink(missing_ok=True)
            hydra_dir = out / ".hydra"
            (hydra_dir / "hydra.yaml").unlink(missing_ok=True)  # (the old run's Hydra settings: not this one's)
            hydra_dir.mkdir(exist_ok=True)
            (hydra_dir / "config.yaml").write_text(config_yaml)
            (hydra_dir / "overrides.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(list(self._overrides))))
            recorder = open_recorder(self._experiment, out / LOG_FILE, self._overrides, config_yaml)
            try:
                recorder.write_rows(self.trajectory.rows)
            finally:
                recorder.close(self.metrics)
            write_json_atomic(out / METRICS_FILE, {**self.metrics, "overrides": self._overrides,
                                                   "seed": self.config.get("seed")})
        return out


def _format(value) -> str:
    """A Python value as the command line writes it (numbers, NumPy's
    included, and sequences of them: ``x0=np.array([...])``)."""
    import numbers

    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_format(v) for v in value) + "]"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))
    return str(value)


def overrides_list(controller: Optional[str], scenario: Optional[str], overrides, kwargs) -> list[str]:
    """The CLI override strings for :func:`run`'s arguments."""
    out = []
    if controller is not None:
        out.append(f"controller={controller}")
    if scenario is not None:
        out.append(f"scenario={scenario}")
    if isinstance(overrides, Mapping):
        out += [f"{k}={_format(v)}" for k, v in overrides.items()]
    elif overrides is not None:
        if isinstance(overrides, str):
            raise TypeError("overrides: a list of 'key=value' strings or a dict, not one string")
        listed = list(overrides)
        bad = next((o for o in listed if not isinstance(o, str)), None)
        if bad is not None:
            raise ConfigError(f"overrides: each one a 'key=value' string, got {bad!r}")
        out += [o.strip() for o in listed]
    out += [f"{k}={_format(v)}" for k, v in kwargs.items()]
    from cpsmc.config.compose import override_key

    seen: dict[str, str] = {}
    for override in out:
        key = override_key(override)
        if key in seen:
            raise ConfigError(f"{key}: given twice ({seen[key]!r} and {override!r}); give each key once")
        seen[key] = override
    return out


def column_names(exp) -> list[str]:
    """Names of the log columns of a built experiment, in order."""
    names = list(BASE_COLUMNS) + list(exp.controller.state_labels())
    for topic, _, fields, _ in exp.log_channels():
        prefix = topic.strip("/").split("/")[0]  # /estimate/state: estimate.theta beside theta
        names += [f"{prefix}.{name}" if name in names else name for name, _ in fields]
    return names


def run(controller: Optional[str] = None, scenario: Optional[str] = None,
        overrides: Optional[Iterable[str] | Mapping] = None, **kwargs) -> Result:
    """Compose the config the CLI would (``conf/`` + the overrides), run it,
    and return its :class:`Result`. A bad value raises
    :class:`cpsmc.common.errors.ConfigError` with the CLI's one-line message.

    controller, scenario: group options (``"asta"``, ``"uncertainty"``);
    overrides: dotted ``key=value`` strings or a dict; kwargs: more overrides
    (``duration=2.0``, ``seed=3``). ``hal=can`` drives the cart over CAN in
    wall-clock time (the virtual cart unless ``hal.virtual_cart=false``), as
    the command line does; its metrics hold the loop's statistics
    (``metrics["loop"]``). A Monte Carlo study is for the command line.
    """
    from cpsmc.config.build import build
    from cpsmc.config.compose import compose
    from cpsmc.config.explain import one_line
    from cpsmc.config.typed import typed_config

    ov = overrides_list(controller, scenario, overrides, kwargs)
    try:
        cfg = compose(ov)
    except Exception as exc:
        raise ConfigError(one_line(exc)) from None
    config = typed_config(cfg)
    if config.montecarlo is not None:
        raise ConfigError("experiment: cpsmc.run runs single runs; use the cpsmc command for "
                          "experiment=montecarlo")
    if config.live.enabled:  # (the command line serves it beside the run; this call would serve nothing)
        raise ConfigError("live: the live view is served by the command line (python experiments/run.py "
                          "live=true ...), not by cpsmc.run")
    exp = build(config)
    for line in exp.never_happens():
        warnings.warn(line, stacklevel=2)
    result = exp.run()
    return Result(result.metrics, Trajectory(result.log, column_names(exp)), exp.resolved, exp, ov)


def simulate(model, controller, scenario=None, duration: float = 10.0, dt: float = 1e-4,
             x0=(0.1, 0.0, 0.0, 0.0), engine: str = "auto") -> Result:
    """Run objects built by hand: ``model`` (a :class:`cpsmc.core.model.CartPoleModel`,
    the true plant), ``controller`` (a controller instance on its own design
    model), ``scenario`` (a :class:`cpsmc.core.scenarios.Scenario` or None), for
    ``duration`` s with RK4 step ``dt`` (s; the controller's Ts must be a
    multiple of it), every control period logged.

        >>> import cpsmc
        >>> from cpsmc.core.model import CartPoleModel
        >>> from cpsmc.core.surface import sliding_surface
        >>> from cpsmc.controllers import STA
        >>> model = CartPoleModel(convention="paper")
        >>> sta = STA(sliding_surface(model, [1.0, 3.2, 8.2]), Ts=1e-3, lam=0.5, W=0.5)
        >>> r = cpsmc.simulate(model, sta, duration=3.0, dt=1e-3)
        >>> r.metrics["status"], len(r.trajectory["t"])
        ('ok', 3001)
    """
    from cpsmc.engine.closed_loop import RunSettings, run_closed_loop
    from cpsmc.controllers.base import Controller
    from cpsmc.core.model import CartPoleModel
    from cpsmc.plants.ode import AnalyticPlant

    if not isinstance(model, CartPoleModel):
        raise TypeError(f"model: a cpsmc.core.model.CartPoleModel, got {type(model).__name__} {model!r:.40}")
    if not isinstance(controller, Controller):
        raise TypeError(f"controller: a controller instance (cpsmc.Controller), got "
                        f"{type(controller).__name__} {controller!r:.40}")

    plant = AnalyticPlant(model, dt, x0=x0, scenario=scenario)
    try:
        settings = RunSettings(duration_s=duration, dt=dt, Ts=controller.Ts, log_dt=None)
    except ValueError as exc:  # named as this function's argument
        raise ValueError(re.sub(r"^duration_s:", "duration:", str(exc))) from None
    u_ref = model.params.M * model.params.g
    out = run_closed_loop(plant, controller, settings, u_ref, engine=engine)
    metrics = {"controller": controller.name, "scenario": plant.scenario.name, "plant": "ode",
               "model": model.convention, **out.metrics}
    names = list(BASE_COLUMNS) + list(controller.state_labels())
    config = {"controller": controller.describe(), "scenario": plant.scenario.describe(),
              "plant": {"backend": "ode", "model": model.convention, "dt": dt,
                        **dataclasses.asdict(model.params)},
              "duration": duration, "x0": list(map(float, x0))}
    return Result(metrics, Trajectory(out.log, names), config)


def load_sweep(directory, all_config: bool = False):
    """A sweep's results as a pandas DataFrame, one row per job: ``status``,
    every scalar metric of its ``metrics.json`` (nested ones flattened:
    ``loop.missed_deadlines``), the resolved config values that vary across
    the sweep (or all of them with ``all_config``), dotted
    (``controller.name``, ``scenario.amplitude_N``), prefixed ``config.``,
    and ``log``, the path of its ``run.mcap`` (None if it has none). Needs pandas.

        >>> frame = cpsmc.load_sweep(sweep_dir)                       # doctest: +SKIP
        >>> frame.groupby("config.controller.name")["ise"].mean()     # doctest: +SKIP
    """
    try:
        import pandas as pd
    except ImportError:
        raise ImportError("load_sweep needs pandas: pip install pandas") from None
    from cpsmc.analysis.report import collect, flatten, job_config, varied_keys

    jobs = collect(Path(directory))
    if not jobs:
        raise FileNotFoundError(f"no job directories with results in {directory}")
    configs = [job_config(job) for job in jobs]
    keys = list(dict.fromkeys(k for c in configs for k in c)) if all_config else varied_keys(configs)
    rows = []
    for job, cfg in zip(jobs, configs):
        own = {k: v for k, v in job.items() if k != "job_dir" and not k.startswith("_")}
        metrics = {k: v for k, v in flatten(own).items() if not isinstance(v, (list, dict))}
        log = Path(job["job_dir"]) / "run.mcap"
        rows.append({"status": job["status"], **metrics, **{f"config.{k}": _cell(cfg.get(k)) for k in keys},
                     "job_dir": job["job_dir"], "log": str(log) if log.exists() else None})
    return pd.DataFrame(rows)


def _cell(value):
    return repr(value) if isinstance(value, (list, dict)) else value


__all__ = ["Result", "Trajectory", "load_sweep", "run", "simulate"]
