"""The one place cpsmc uses Hydra's private modules (``hydra._internal``).

The command line checks a config before Hydra runs it (:func:`cpsmc.app.cli.preflight`):
it must compose exactly as ``@hydra.main`` will, with the same primary
config directory, ``--config-dir``, ``--config-name``, search-path plugins
and run mode. Hydra's public ``compose`` API does not build that search path
nor take a run mode, so :class:`Composer` creates Hydra's main object as
``@hydra.main`` does.

A single run is then started from that very composition
(:meth:`Composer.run`), with the steps of Hydra's own ``Hydra.run``
(callbacks, logging, the public ``hydra.core.utils.run_job`` that every
launcher calls): ``@hydra.main`` would compose the same config twice more
(once to read ``hydra.mode``, once to run). A sweep starts with Hydra's own
``Hydra.multirun`` (:meth:`Composer.multirun`), without the composition
that only reads ``hydra.mode``, which the preflight has read. (With
``hydra.verbose`` the command line hands over to ``@hydra.main``: Hydra
prints its debug information while composing.)

The jobs of a sweep that share their config-group choices differ only in
values: :class:`SweepJobs` composes such a group of jobs once with Hydra's
public ``ConfigLoader.load_sweep_config`` and gives each job a copy with its
values applied by Hydra's own override step, then the ``hydra.overrides``
lists and ``hydra.job.override_dirname`` Hydra would have written for it
(Hydra's loader has no public step for either).

Nothing here assigns to Hydra's classes or modules. Covered by
``tests/test_reliability.py::test_a_sweep_composes_each_job_once_and_writes_what_plain_hydra_writes``,
``tests/test_cli.py::test_a_single_run_is_composed_once_and_writes_what_plain_hydra_writes``,
``tests/test_sweeps.py::test_a_job_composed_from_its_groups_composition_is_hydras_composition``
and by every command-line test.
"""

from __future__ import annotations

import os

#: The module of the command line's ``@hydra.main`` task function
#: (:func:`cpsmc.app.cli.console_main`): a relative ``--config-path`` is
#: relative to it, for Hydra.
TASK_MODULE = "cpsmc.app.cli"


def hydra_reading(argv: list[str]):
    """``@hydra.main``'s own parse of the command line (an unknown flag: its
    usage message, exit code 2): the namespace Hydra would act on."""
    from hydra._internal.utils import get_args_parser

    return get_args_parser().parse_args(argv)


class Composer:
    """Hydra's own composition for the command line's flags: the same primary
    config directory (``--config-path``), extra directory (``--config-dir``,
    where Hydra puts it in the search path), config name (``--config-name``),
    search-path plugins and logging configs as the run will see."""

    def __init__(self, flags: dict):
        # Hydra's own main object and search path, exactly as @hydra.main
        # builds them: the public compose API (hydra.initialize + compose)
        # builds a different search path (no --config-dir, no search-path
        # plugins), and has no run mode for a multirun composition.
        from hydra._internal.hydra import Hydra
        from hydra._internal.utils import compute_search_path_dir, create_config_search_path
        from hydra.core.config_search_path import SearchPathQuery
        from hydra.core.global_hydra import GlobalHydra

        from cpsmc.config.compose import CONF_DIR, register

        register()
        primary = flags.get("config_path")
        if primary is None:
            primary = f"file://{CONF_DIR}"
        else:  # where @hydra.main looks for it: relative to the module of its task function
            primary = compute_search_path_dir(None, TASK_MODULE, primary)
            primary = primary if primary.startswith("pkg://") else f"file://{primary}"
        self.config_name = flags.get("config_name") or "config"
        search_path = create_config_search_path(primary)
        if flags.get("config_dir"):
            extra = os.path.abspath(flags["config_dir"])
            if not os.path.isdir(extra):
                raise ValueError(f"--config-dir: {extra} is not a directory")
            search_path.prepend(provider="command-line", path=f"file://{extra}",
                                anchor=SearchPathQuery(provider="schema"))
        GlobalHydra.instance().clear()
        self.hydra = Hydra.create_main_hydra2(task_name="run", config_search_path=search_path)

    def compose(self, overrides: list[str], multirun: bool = False, sweeps: bool = False):
        from hydra.types import RunMode

        from cpsmc.config.compose import below_a_null

        def compose(some):
            return self.hydra.compose_config(config_name=self.config_name, overrides=list(some),
                                             run_mode=RunMode.MULTIRUN if multirun else RunMode.RUN,
                                             with_log_configuration=False, validate_sweep_overrides=sweeps)

        try:
            return compose(overrides)
        except AssertionError as exc:
            raise below_a_null(exc, list(overrides), compose)

    def mode(self, overrides: list[str]):
        """``hydra.mode`` as the config sets it (None: the command line decides), as ``@hydra.main`` reads it."""
        return self.hydra.get_mode(config_name=self.config_name, overrides=list(overrides))

    def run(self, cfg, run_dir: str, task_function) -> None:
        """Run ``task_function`` once in ``run_dir`` on ``cfg``, a composition of
        :meth:`compose` for a single run, exactly as ``Hydra.run`` does after
        composing. First ``cfg`` becomes the composition ``Hydra.run`` would
        have made of the command line: ``hydra.run.dir`` is ``run_dir`` (what
        the override ``hydra.run.dir=...`` gives) and, where the config leaves
        ``hydra.mode`` unset, ``hydra.mode=RUN`` is among the Hydra overrides
        and is the mode (what ``@hydra.main`` adds to the command line). Then:
        the config's callbacks, Hydra's logging, ``run_job`` (the output
        directory, ``.hydra/``, the job's log), and a job's exception reported
        as Hydra reports it (exit code 1)."""
        from hydra._internal.callbacks import Callbacks
        from hydra._internal.utils import run_and_report
        from hydra.core.utils import configure_log, run_job, setup_globals
        from hydra.types import HydraContext, RunMode
        from omegaconf import open_dict

        with open_dict(cfg):
            cfg.hydra.run.dir = run_dir
            if cfg.hydra.mode is None:
                cfg.hydra.overrides.hydra.append("hydra.mode=RUN")
                cfg.hydra.mode = RunMode.RUN

        def go():
            setup_globals()
            configure_log(cfg.hydra.hydra_logging, cfg.hydra.verbose)
            callbacks = Callbacks(cfg)
            callbacks.on_run_start(config=cfg, config_name=self.config_name)
            ret = run_job(hydra_context=HydraContext(config_loader=self.hydra.config_loader, callbacks=callbacks),
                          task_function=task_function, config=cfg, job_dir_key="hydra.run.dir",
                          job_subdir_key=None, configure_logging=True)
            callbacks.on_run_end(config=cfg, config_name=self.config_name, job_return=ret)
            _ = ret.return_value  # a job that raised raises here, as in Hydra.run

        run_and_report(go)

    def multirun(self, overrides: list[str], task_function, mode) -> None:
        """Run the sweep of ``overrides`` (the whole command line's, with what
        the preflight added) as ``@hydra.main`` does after reading the mode:
        ``hydra.mode=MULTIRUN`` added unless the config says so (``mode``,
        its ``hydra.mode``), then Hydra's own ``Hydra.multirun`` (one
        composition, its sweeper, its callbacks); a job's exception reported
        as Hydra reports it."""
        import warnings

        from hydra._internal.utils import run_and_report
        from hydra.types import RunMode

        overrides = list(overrides)
        if mode != RunMode.MULTIRUN:
            if mode == RunMode.RUN:
                warnings.warn("\n\tRunning Hydra app with --multirun, overriding with `hydra.mode=MULTIRUN`.",
                              UserWarning)
            overrides.append("hydra.mode=MULTIRUN")
        run_and_report(lambda: self.hydra.multirun(config_name=self.config_name, task_function=task_function,
                                                   overrides=overrides))

    def group_options(self, group: str) -> list[str]:
        return self.hydra.config_loader.get_group_options(group)

    def close(self) -> None:
        from hydra.core.global_hydra import GlobalHydra

        GlobalHydra.instance().clear()


class SweepJobs:
    """The composition of each job of a sweep, as
    ``ConfigLoader.load_sweep_config(master, job)`` makes it, where jobs
    that choose the same config groups share one composition.

    Hydra composes a job in two steps: the defaults list and the merge of
    its configs, which only the config-group overrides decide (and the
    search path), then the value overrides applied to the merged config. The
    first step is the costly one. So the group overrides
    (in their order) that two or more jobs share are composed once with
    Hydra's own ``load_sweep_config``; each of those jobs gets a deep copy
    with its value overrides applied by Hydra's override step, and the
    ``hydra.overrides.task`` list and ``hydra.job.override_dirname`` that
    Hydra computes from the whole job. Every other job is composed whole by
    ``load_sweep_config``: one alone with its groups, one that overrides a
    ``hydra.*`` key (the ``hydra`` node depends on it in more ways) or holds
    a sweep (Hydra refuses it in a job, with its own message), every
    job when the config sets ``hydra.searchpath`` (it changes which groups
    exist), and a job whose values do not apply (Hydra's own composition
    then gives its error). Whether a key is a group is the config loader's
    answer (``ConfigLoader.list_groups``), the set Hydra classifies an
    override by when the search path is the loader's.

    The compositions of a sweep's jobs are made one after another before any
    job runs (:class:`hydra_plugins.cpsmc_sweeper.CpsmcSweeper`), so a shared
    one reads the same files its jobs' own would have read.
    """

    def __init__(self, config_loader, master, jobs):
        """``jobs``: every job's overrides, for the groups they share."""
        import collections

        from hydra.core.override_parser.overrides_parser import OverridesParser

        self.loader, self.master = config_loader, master
        self.listed: dict[str, set] = {}  # a group path -> the groups in it
        self.shared: dict[tuple, object] = {}  # group overrides -> their composition
        self.plans: dict[tuple, tuple] = {}  # a job -> (its parsed overrides, which are groups, its group overrides)
        if master.hydra.get("searchpath"):
            return
        parser = OverridesParser.create()  # as Hydra's loader parses a job
        for job in map(tuple, jobs):
            try:
                parsed = parser.parse_overrides(list(job))
                if any(o.is_hydra_override() or o.key_or_group == "hydra" or o.is_sweep_override() for o in parsed):
                    continue  # (Hydra refuses a sweep in a job; a hydra.* value shapes the hydra node)
                is_group = [not isinstance(o.value(), dict) and self.is_group(o.key_or_group) for o in parsed]
            except Exception:  # Hydra's own composition of the job says why
                continue
            self.plans[job] = parsed, is_group, tuple(t for t, group in zip(job, is_group) if group)
        uses = collections.Counter(plan[2] for plan in self.plans.values())
        self.plans = {job: plan for job, plan in self.plans.items() if uses[plan[2]] > 1}

    def is_group(self, path: str) -> bool:
        """Whether Hydra's loader has a config group at ``path`` (``a/b``)."""
        parent, _, name = path.rpartition("/")
        if parent not in self.listed:  # (each listing costs Hydra a copy of its repository: once per parent)
            self.listed[parent] = set(self.loader.list_groups(parent))
        return name in self.listed[parent]

    def compose(self, job: list[str]):
        """The composed config of the job with these overrides (its sweep's values)."""
        from cpsmc.config.compose import below_a_null

        try:
            return self._compose(job)
        except AssertionError as exc:
            raise below_a_null(exc, list(job), lambda some: self.loader.load_sweep_config(self.master, list(some)))

    def _compose(self, job: list[str]):
        import copy

        from hydra._internal.config_loader_impl import ConfigLoaderImpl, get_overrides_dirname
        from omegaconf import OmegaConf

        plan = self.plans.get(tuple(job))
        if plan is None:
            return self.loader.load_sweep_config(self.master, list(job))
        parsed, is_group, key = plan
        try:
            if key not in self.shared:
                self.shared[key] = self.loader.load_sweep_config(self.master, list(key))
            cfg = copy.deepcopy(self.shared[key])
            ConfigLoaderImpl._apply_overrides_to_config([o for o, group in zip(parsed, is_group) if not group], cfg)
        except Exception:  # Hydra's own composition of the whole job gives its error
            return self.loader.load_sweep_config(self.master, list(job))
        task = list(cfg.hydra.overrides.task)
        own = task[:len(task) - len(key)]  # what the config itself lists, before the group overrides
        cfg.hydra.overrides.task = own + [o.input_line for o in parsed]
        names = cfg.hydra.job.config.override_dirname
        cfg.hydra.job.override_dirname = get_overrides_dirname(
            overrides=parsed, kv_sep=names.kv_sep, item_sep=names.item_sep, exclude_keys=names.exclude_keys)
        OmegaConf.copy_cache(from_config=self.master, to_config=cfg)
        return cfg
