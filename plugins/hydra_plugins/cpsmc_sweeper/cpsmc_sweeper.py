"""A sweep that composes each job once and refuses a bad one before any runs.

:class:`CpsmcSweeper` does what Hydra's basic sweeper does (the cartesian
product of the sweep overrides and ``hydra.sweeper.params``, in batches of
``max_batch_size``), with one difference of order: it composes *every* job
first (as ``ConfigLoader.load_sweep_config`` does, jobs that choose the same
config groups from one composition of those groups:
:class:`cpsmc.config.hydra_private.SweepJobs`), checks
its targets and builds it (:func:`cpsmc.app.cli.check_job`), and only then
claims the sweep directory and launches. A bad job ends the command with
one line and exit code 2, and nothing is written. The compositions are
handed to :class:`CpsmcLauncher` (the basic launcher's loop: the jobs one
after another in this process), so each job is composed once; any other
launcher (joblib, submitit) composes its jobs again in its own workers, as
it always does.

Both implement Hydra's public plugin interfaces (``hydra.plugins.sweeper``,
``hydra.plugins.launcher``, ``hydra.core.utils.run_job``); nothing of Hydra's
is patched.
"""

from __future__ import annotations

import itertools
import logging
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.utils import JobReturn, configure_log, filter_overrides, run_job, setup_globals
from hydra.errors import HydraException
from hydra.plugins.launcher import Launcher
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict

log = logging.getLogger(__name__)


def job_overrides(overrides, max_batch_size: Optional[int]) -> List[List[List[str]]]:
    """Batches of jobs' overrides from parsed overrides: each sweep override
    contributes its values, the product of all is the jobs (in the basic
    sweeper's order: the first key varies slowest)."""
    lists: Dict[str, List[str]] = {}
    for override in overrides:
        key = override.get_key_element()
        if override.is_sweep_override():
            if not override.is_discrete_sweep():
                raise HydraException(f"{key}: the cpsmc sweeper sweeps lists and ranges, not "
                                     f"{override.value_type.name}")
            lists[key] = [f"{key}={value}" for value in override.sweep_string_iterator()]
            if not lists[key]:
                what = "matches no option" if override.value_type.name == "GLOB_CHOICE_SWEEP" else "has no value"
                raise ValueError(f"{key}: {override.input_line.partition('=')[2]} {what}: a sweep of no jobs")
        else:
            lists[key] = [f"{key}={override.get_value_element_as_str()}"]
    jobs = [list(job) for job in itertools.product(*lists.values())]
    size = len(jobs) if max_batch_size in (None, -1) else max_batch_size
    if size is not None and size <= 0 and jobs:
        raise HydraException(f"hydra.sweeper.max_batch_size: must be a positive number or null, got {max_batch_size}")
    return [jobs[i:i + size] for i in range(0, len(jobs), size)] if jobs else []


class CpsmcLauncher(Launcher):
    """The jobs one after another in this process, each from the composition
    the sweeper made (:attr:`composed`) or, for a job it did not compose,
    from Hydra's config loader."""

    def __init__(self) -> None:
        self.config: Optional[DictConfig] = None
        self.task_function: Optional[TaskFunction] = None
        self.hydra_context: Optional[HydraContext] = None
        self.composed: Dict[tuple, DictConfig] = {}

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        setup_globals()
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        log.info(f"Launching {len(job_overrides)} jobs locally")
        runs = []
        for idx, overrides in enumerate(job_overrides, start=initial_job_idx):
            log.info(f"\t#{idx} : {' '.join(filter_overrides(overrides))}")
            cfg = self.composed.pop(tuple(overrides), None)
            if cfg is None:
                cfg = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
            with open_dict(cfg):
                cfg.hydra.job.id = idx
                cfg.hydra.job.num = idx
            runs.append(run_job(hydra_context=self.hydra_context, task_function=self.task_function, config=cfg,
                                job_dir_key="hydra.sweep.dir", job_subdir_key="hydra.sweep.subdir"))
            configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        return runs


class CpsmcSweeper(Sweeper):
    """Hydra's basic sweep, every job composed and checked before any runs."""

    def __init__(self, max_batch_size: Optional[int] = None, params: Optional[Dict[str, str]] = None) -> None:
        self.max_batch_size = max_batch_size
        self.params = dict(params or {})
        self.config: Optional[DictConfig] = None
        self.hydra_context: Optional[HydraContext] = None
        self.launcher: Optional[Launcher] = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        from hydra.core.plugins import Plugins

        self.config, self.hydra_context = config, hydra_context
        self.launcher = Plugins.instance().instantiate_launcher(hydra_context=hydra_context,
                                                                task_function=task_function, config=config)

    def sweep(self, arguments: List[str]) -> Any:
        from cpsmc.app.cli import check_job, claim_output_dir, refuse
        from cpsmc.common.errors import ConfigError
        from cpsmc.config.explain import one_line
        from cpsmc.config.hydra_private import SweepJobs

        parser = OverridesParser.create(config_loader=self.hydra_context.config_loader)
        composed = {}
        try:
            overrides = parser.parse_overrides([f"{k}={v}" for k, v in self.params.items()] + list(arguments))
            batches = job_overrides(overrides, self.max_batch_size)
            every = [job for batch in batches for job in batch]
            jobs = SweepJobs(self.hydra_context.config_loader, self.config, every)
            memo = {}  # (a Monte Carlo's other controllers, composed once for all its shards)
            for number, job in enumerate(every):
                try:
                    cfg = jobs.compose(list(job))
                    check_job(cfg, memo)
                except Exception as exc:  # said with the job it is in
                    raise ConfigError(f"{one_line(exc)} (job #{number}: {' '.join(filter_overrides(job))})") from exc
                composed[tuple(job)] = cfg
            sweep_dir = str(self.config.hydra.sweep.dir)
            claim_output_dir("hydra.sweep.dir", sweep_dir, multirun=True)
            OmegaConf.save(self.config, Path(sweep_dir) / "multirun.yaml")
        except Exception as exc:  # one line, exit 2 (cpsmc.app.cli.refuse); nothing written before the claim
            refuse(exc)
        if isinstance(self.launcher, CpsmcLauncher):
            self.launcher.composed = composed
        returns, first = [], 0
        for batch in batches:
            results = self.launcher.launch(batch, initial_job_idx=first)
            for result in results:
                _ = result.return_value  # a job that raised raises here, as with the basic sweeper
            first += len(batch)
            returns.append(results)
        return returns
