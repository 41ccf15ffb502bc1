"""Command-line front door: validate the overrides, then hand over to Hydra.

Before Hydra creates any output directory, :func:`preflight` composes the
config for the given overrides (each value of each sweep, for ``-m``) and
builds the experiment, so a bad input ends with one line naming the key,
exit code 2, and nothing written. ``CPSMC_DEBUG=1`` shows the traceback.
"""

from __future__ import annotations

import os
import sys
from typing import Callable, Iterable, Optional

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Glob, IntervalSweep

from cpsmc.prepare import prepare as build
from cpsmc.errors import one_line

# Hydra flags after which no run happens (help, printing the config, ...).
_INFO_FLAGS = {"--help", "-h", "--hydra-help", "--version", "--cfg", "-c", "--info", "-i",
               "--shell-completion", "-sc", "--resolve", "--package", "-p"}
_INFO_CHOICES = {"all", "config", "defaults", "defaults-tree", "plugins", "searchpath"}
_HELP_FLAGS = {"--help", "-h", "--hydra-help", "--version", "--shell-completion", "-sc"}
_FLAGS_WITH_VALUE = {"--config-path", "-cp", "--config-name", "-cn", "--config-dir", "-cd",
                     "--experimental-rerun"}


def parse_argv(argv: Iterable[str]) -> tuple[list[str], bool, bool, dict]:
    """(overrides, multirun, info_only, {flag: value}) from the command line,
    with Hydra's spellings: ``-cd X``, ``--config-dir X``, ``--config-dir=X``."""
    overrides, multirun, info, flags = [], False, False, {}
    names = {"-cp": "config_path", "--config-path": "config_path", "-cn": "config_name",
             "--config-name": "config_name", "-cd": "config_dir", "--config-dir": "config_dir",
             "--experimental-rerun": "rerun"}
    args = list(argv)
    i = 0
    while i < len(args):
        arg = args[i]
        flag, eq, value = arg.partition("=")
        if arg in ("-m", "--multirun"):
            multirun = True
        elif arg in _INFO_FLAGS or flag in _INFO_FLAGS:
            info = True
            nxt = args[i + 1] if i + 1 < len(args) else None
            if not eq and nxt is not None and (arg in ("--cfg", "-c", "--package", "-p")
                                               or (arg in ("--info", "-i") and nxt in _INFO_CHOICES)):
                i += 1  # the flag's value, not an override
        elif flag in names and (eq or flag == arg):
            if not eq:
                i += 1
                value = args[i] if i < len(args) else ""
            flags[names[flag]] = value
        elif not arg.startswith("-"):
            overrides.append(arg)
        i += 1
    return overrides, multirun, info, flags


def _sweep_values(ov, group_options=None) -> list[str]:
    """The values to validate of one sweep: each choice or range value, a
    glob's matches among the group's options, or an interval's two ends (what
    an optimiser such as Optuna may reach)."""
    value = ov.value()
    if isinstance(value, IntervalSweep):
        return [str(value.start), str(value.end)]
    if isinstance(value, Glob):
        options = group_options(ov.get_key_element()) if group_options else []
        matches = value.filter([o for o in options if not o.endswith("_schema")])
        if not matches:
            raise ValueError(f"{ov.get_key_element()}: glob matches no option")
        return matches
    return list(ov.sweep_string_iterator())


def _candidates(overrides: list[str], sweep_params: dict, group_options=None) -> list[list[str]]:
    """Override lists to validate: each value of each sweep, the rest at their first value."""
    parser = OverridesParser.create()
    parsed = parser.parse_overrides(overrides)
    axes: list[tuple[str, list[str]]] = []
    for text, ov in zip(overrides, parsed):
        if ov.is_sweep_override():
            axes.append((ov.get_key_element(), _sweep_values(ov, group_options)))
        else:
            axes.append((None, [text]))  # type: ignore[arg-type]
    given = {key for key, _ in axes if key}
    for key, spec in (sweep_params or {}).items():
        if key in given:
            continue
        ov = parser.parse_override(f"{key}={spec}")
        values = _sweep_values(ov, group_options) if ov.is_sweep_override() else [str(spec)]
        axes.append((key, values))

    def combo(pick: dict[int, str]) -> list[str]:
        out = []
        for i, (key, values) in enumerate(axes):
            value = pick.get(i, values[0])
            out.append(value if key is None else f"{key}={value}")
        return out

    combos = [combo({})]
    for i, (key, values) in enumerate(axes):
        if key is not None:
            combos.extend(combo({i: v}) for v in values[1:])
    return combos


#: What a config may instantiate (Hydra builds every ``_target_`` it finds under
#: ``hydra``: callbacks, launchers, sweepers, samplers). Configs are trusted like
#: code, and still limited to the project's own classes and the plugins it uses.
ALLOWED_TARGETS = ("cpsmc.", "hydra._internal.", "hydra.core.", "hydra_plugins.hydra_joblib_launcher.",
                   "hydra_plugins.hydra_submitit_launcher.", "hydra_plugins.hydra_optuna_sweeper.",
                   "optuna.samplers.", "optuna.pruners.")


#: What Python's logging may build from ``hydra.job_logging`` / ``hydra.hydra_logging``:
#: its ``()`` factory and ``class`` keys (logging.config.dictConfig calls them).
ALLOWED_LOGGING = ("logging.", "hydra.")


def check_targets(node, path: str = "") -> None:
    """Refuse any ``_target_`` outside :data:`ALLOWED_TARGETS`, and any logging
    factory (``()``, ``class``) outside :data:`ALLOWED_LOGGING`, anywhere in the
    config: everything Hydra or logging would call."""
    if isinstance(node, dict):
        logging_node = path.split(".")[:2] in (["hydra", "job_logging"], ["hydra", "hydra_logging"])
        for key, value in node.items():
            where = f"{path}.{key}" if path else str(key)
            if key == "_target_" and not (isinstance(value, str) and value.startswith(ALLOWED_TARGETS)):
                raise ValueError(f"{where}: {value!r} is not a target cpsmc instantiates "
                                 f"(allowed: {', '.join(p.rstrip('.') for p in ALLOWED_TARGETS)})")
            if logging_node and key in ("()", "class") and not (isinstance(value, str)
                                                                 and value.startswith(ALLOWED_LOGGING)):
                raise ValueError(f"{where}: {value!r} is not a logging factory cpsmc lets Python's logging "
                                 f"call (allowed: {', '.join(p.rstrip('.') for p in ALLOWED_LOGGING)})")
            check_targets(value, where)
    elif isinstance(node, list):
        for i, value in enumerate(node):
            check_targets(value, f"{path}[{i}]")


class Composer:
    """Hydra's own composition for the command line's flags: the same primary
    config directory (``--config-path``), extra directory (``--config-dir``,
    where Hydra puts it in the search path), config name (``--config-name``),
    search-path plugins and logging configs as the run will see."""

    def __init__(self, flags: dict):
        from hydra._internal.hydra import Hydra
        from hydra._internal.utils import create_config_search_path
        from hydra.core.config_search_path import SearchPathQuery
        from hydra.core.global_hydra import GlobalHydra

        from cpsmc.config import CONF_DIR, register

        register()
        primary = flags.get("config_path")
        if primary is None:
            primary = str(CONF_DIR)
        elif not os.path.isabs(primary) and not primary.startswith("pkg://"):
            primary = os.path.join(os.path.dirname(os.path.abspath(__file__)), primary)  # as hydra.main does
        self.config_name = flags.get("config_name") or "config"
        search_path = create_config_search_path(primary if primary.startswith("pkg://") else f"file://{primary}")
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

        return self.hydra.compose_config(config_name=self.config_name, overrides=list(overrides),
                                         run_mode=RunMode.MULTIRUN if multirun else RunMode.RUN,
                                         with_log_configuration=False, validate_sweep_overrides=sweeps)

    def mode_is_multirun(self, overrides: list[str]) -> bool:
        from hydra.types import RunMode

        return self.hydra.get_mode(config_name=self.config_name, overrides=list(overrides)) == RunMode.MULTIRUN

    def group_options(self, group: str) -> list[str]:
        return self.hydra.config_loader.get_group_options(group)

    def close(self) -> None:
        from hydra.core.global_hydra import GlobalHydra

        GlobalHydra.instance().clear()


def preflight(overrides: list[str], multirun: bool, flags: dict | None = None,
              claim: Callable | None = None):
    """Compose and build every candidate config exactly as Hydra will (same
    config dir, name, search path, logging configs); raises on the first bad
    one. ``claim(base, multirun)``: the override that fixes the output
    directory (:func:`output_dir`), decided from the first composition.
    Returns (the composition of the fixed overrides, hydra.* included, whether
    the run is a multirun, the claim's override or None).

    A sweep of the basic sweeper and launcher (at most PRECOMPOSE_MAX_JOBS
    jobs) is composed here job by job, exactly as the launcher would, and
    those very compositions are handed to Hydra (:class:`Precomposed`), so
    each job is composed once; any other sweep is checked on candidates (each
    value of each sweep once) and composed again by its launcher."""
    from omegaconf import OmegaConf

    composer = Composer(flags or {})
    try:
        # hydra.mode=MULTIRUN makes a sweep without -m (on the command line, or in
        # another primary config); asking Hydra costs a composition, so only then.
        maybe_mode = any(o.lstrip("+~").startswith("hydra.mode") for o in overrides) or \
            bool((flags or {}).get("config_name") or (flags or {}).get("config_dir"))
        if not multirun and maybe_mode and composer.mode_is_multirun(overrides):
            multirun = True
        if not multirun:
            for text, ov in zip(overrides, OverridesParser.create().parse_overrides(overrides)):
                if ov.is_sweep_override():
                    raise ValueError(f"{ov.get_key_element()}: {text.partition('=')[2]} is a sweep: add -m to run "
                                     f"each value, or write a list as [a,b]")
        fixed = overrides
        if multirun:
            parsed = OverridesParser.create().parse_overrides(overrides)
            fixed = [text for text, ov in zip(overrides, parsed) if not ov.is_sweep_override()]
        # One composition with every fixed override, hydra.* included: it is
        # what Hydra will instantiate from, and what a single run builds.
        base = composer.compose(fixed, multirun=multirun)
        check_targets(OmegaConf.to_container(base, resolve=False))
        task = lambda cfg: OmegaConf.masked_copy(cfg, [key for key in cfg if key != "hydra"])  # noqa: E731
        check_store(task(base))
        claimed = claim(base, multirun) if claim else None
        if not multirun:
            build(task(base))
            return base, False, claimed
        if precompose(composer, overrides + ([claimed] if claimed else []), base, task):
            return base, True, claimed
        # hydra.* overrides do not change the task config, except the search
        # path (a tuned controller lives in its sweep directory).
        user = [o for o in overrides
                if not o.lstrip("+~").startswith("hydra") or o.startswith("hydra.searchpath=")]
        sweep_params = dict(base.hydra.sweeper.get("params") or {})
        for cand in _candidates(user, sweep_params, composer.group_options):
            cfg = composer.compose(cand)
            check_targets(OmegaConf.to_container(cfg, resolve=False))
            build(task(cfg))
        return base, True, claimed
    finally:
        composer.close()


#: Up to this many jobs the preflight composes a basic sweep job by job and
#: hands the compositions to Hydra (about 0.1 s and a few hundred kB each);
#: a larger sweep is checked on candidates and composed by its launcher.
PRECOMPOSE_MAX_JOBS = 200
BASIC_SWEEPER = "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"
BASIC_LAUNCHER = "hydra._internal.core_plugins.basic_launcher.BasicLauncher"


class Precomposed:
    """Compositions the preflight made, keyed as Hydra's config loader is
    called for them ((config name, overrides, run mode)), each handed out
    once (:func:`install` wraps ``ConfigLoaderImpl.load_configuration`` in this
    process); anything else composes as usual."""

    configs: dict = {}
    #: Jobs of the last precomposed sweep not found in the results store (None: not precomposed).
    jobs_to_run: Optional[int] = None

    @classmethod
    def job_configs(cls) -> list:
        """The jobs' compositions not handed out yet (all of them before the sweep starts)."""
        from hydra.types import RunMode

        return [cfg for (_, _, mode), cfg in cls.configs.items() if mode == RunMode.RUN]

    @classmethod
    def install(cls) -> None:
        from hydra._internal.config_loader_impl import ConfigLoaderImpl

        original = ConfigLoaderImpl.load_configuration
        if getattr(original, "precomposed", False):
            return

        def load_configuration(self, config_name, overrides, run_mode, from_shell=True,
                               validate_sweep_overrides=True):
            hit = cls.configs.pop((config_name, tuple(overrides), run_mode), None)
            if hit is not None:
                return hit
            return original(self, config_name, overrides, run_mode, from_shell, validate_sweep_overrides)

        load_configuration.precomposed = True
        ConfigLoaderImpl.load_configuration = load_configuration


def _reusable(cfg) -> bool:
    """With sweep.reuse=true, whether the results store holds this job's finished result."""
    if not cfg.get("sweep") or not cfg.sweep.get("reuse"):
        return False
    from cpsmc.build import to_dict
    from cpsmc.store import ResultStore, Unfileable, job_identity

    plain = to_dict(cfg)
    store = ResultStore.configured(plain["sweep"]["store"], os.getcwd())
    try:
        return store.problem() is None and store.lookup(job_identity(plain)) is not None
    except Unfileable:
        return False


def check_store(cfg) -> None:
    """An explicitly named ``sweep.store`` that is not this user's private
    directory (:mod:`cpsmc.trust`) is refused; the default one is then only
    not used (the runner says so)."""
    from cpsmc.config import SweepConfig
    from cpsmc.errors import ConfigError
    from cpsmc.store import ResultStore

    setting = cfg.get("sweep", {}).get("store") if cfg.get("sweep") else None
    if not setting or setting == SweepConfig.store:
        return
    problem = ResultStore.configured(setting, os.getcwd()).problem()
    if problem is not None:
        raise ConfigError(f"sweep.store: {problem}")


def precompose(composer: "Composer", overrides: list[str], base, task) -> bool:
    """Compose Hydra's master config and every job of a basic sweep exactly
    as Hydra's multirun, basic sweeper and basic launcher will, check and
    build each job, and keep the compositions for Hydra (:class:`Precomposed`).
    False (nothing kept) for another sweeper or launcher, or a larger sweep."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.types import RunMode
    from omegaconf import OmegaConf

    Precomposed.jobs_to_run = None  # until this sweep's are counted
    if base.hydra.sweeper.get("_target_") != BASIC_SWEEPER or base.hydra.launcher.get("_target_") != BASIC_LAUNCHER \
            or os.environ.get("CPSMC_PRECOMPOSE") == "0":  # 0: every job composed by its launcher, as Hydra alone does
        return False
    loader = composer.hydra.config_loader
    config_name = composer.config_name
    kept, to_run = {}, 0
    # Hydra asks for the mode with one composition of the same overrides (it
    # reads only hydra.mode: the base composition's), then composes the master
    # with hydra.mode=MULTIRUN added unless the config itself says MULTIRUN.
    kept[(config_name, tuple(overrides), RunMode.MULTIRUN)] = base
    mode_given = base.hydra.get("mode") == RunMode.MULTIRUN
    master_overrides = list(overrides) + ([] if mode_given else ["hydra.mode=MULTIRUN"])
    params = [f"{k}={v}" for k, v in (base.hydra.sweeper.get("params") or {}).items()]
    parser = OverridesParser.create(config_loader=loader)
    task_overrides = [t for t, ov in zip(master_overrides, parser.parse_overrides(master_overrides))
                      if not ov.is_hydra_override()]
    batches = BasicSweeper.split_arguments(parser.parse_overrides(params + task_overrides),
                                           base.hydra.sweeper.get("max_batch_size"))
    jobs = [list(job) for batch in batches for job in batch]
    if not jobs or len(jobs) > PRECOMPOSE_MAX_JOBS:  # none: a sweep of no values, which the candidates refuse
        return False
    master = loader.load_configuration(config_name=config_name, overrides=master_overrides,
                                       run_mode=RunMode.MULTIRUN)
    if list(master.hydra.overrides.task) != task_overrides:  # not what the sweeper will read: compose as usual
        return False
    kept[(config_name, tuple(master_overrides), RunMode.MULTIRUN)] = master
    hydra_overrides = list(master.hydra.overrides.hydra)
    job_config_name = master.hydra.job.config_name
    for job in jobs:
        key = [*hydra_overrides, *job]
        cfg = loader.load_configuration(config_name=job_config_name, overrides=key, run_mode=RunMode.RUN)
        check_targets(OmegaConf.to_container(cfg, resolve=False))
        job_task = task(cfg)
        if not _reusable(job_task):  # a stored result was built from this very config and code
            build(job_task)
            to_run += 1
        kept[(job_config_name, tuple(key), RunMode.RUN)] = cfg
    Precomposed.configs.clear()  # an earlier command's (in one process: the API, tests) are not this one's
    Precomposed.configs.update(kept)
    Precomposed.jobs_to_run = to_run
    Precomposed.install()
    return True


def check_composes(overrides: list[str], multirun: bool, flags: dict) -> None:
    """The config of these overrides composes and every value resolves."""
    from omegaconf import OmegaConf

    composer = Composer(flags)
    try:
        if multirun:
            parsed = OverridesParser.create().parse_overrides(overrides)
            overrides = [t for t, ov in zip(overrides, parsed) if not ov.is_sweep_override()]
        cfg = composer.compose(overrides, multirun=multirun)
        OmegaConf.to_container(OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"]), resolve=True)
    finally:
        composer.close()


def main(hydra_entry: Callable[[], object], argv: list[str] | None = None) -> None:
    """Run ``hydra_entry`` (a ``@hydra.main`` function) after validating argv."""
    from cpsmc.config import expand_shorthands

    argv = expand_shorthands(sys.argv[1:] if argv is None else list(argv))
    overrides, multirun, info, flags = parse_argv(argv)
    extra = shard_sweep(overrides) if multirun else []
    argv, overrides = argv + extra, overrides + extra
    if info and not any(a in _HELP_FLAGS or a.split("=", 1)[0] in _HELP_FLAGS for a in argv):
        try:  # --cfg, --resolve, --info: the config must compose and resolve, said in one line
            check_composes(overrides, multirun, flags)
        except Exception as exc:
            if os.environ.get("CPSMC_DEBUG"):
                raise
            print(f"error: {one_line(exc)}", file=sys.stderr)
            sys.exit(2)
    if not info:
        try:
            decided = {}

            def decide(base, multirun):
                decided["dir"] = output_dir(base, multirun)
                return decided["dir"][2]

            base, multirun, claimed = preflight(overrides, multirun, flags, claim=decide)
            claim_output_dir(decided["dir"][0], decided["dir"][1], multirun)
            argv = argv + [claimed]
            _validated_already()
        except Exception as exc:  # one line, no traceback: every config error lands here
            if os.environ.get("CPSMC_DEBUG"):
                raise
            print(f"error: {one_line(exc)}", file=sys.stderr)
            sys.exit(2)
    sys.argv = [sys.argv[0], *argv]  # what the @hydra.main entry parses
    from cpsmc import stopping

    with stopping.handling():  # a signal stops the run or the sweep, never mid-write
        hydra_entry()
    status = stopping.exit_status()
    if status is not None:
        print(f"stopped by {stopping.received()}", file=sys.stderr)
        sys.exit(status)


def _validated_already() -> None:
    """Hydra's basic sweeper composes every job of a batch once more only to
    validate it before launching it (and the launcher composes it again):
    the preflight has composed and built every job, so that pass is skipped
    in this process (a third of a sweep's start-up)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

    BasicSweeper.validate_batch_is_legal = lambda self, batch: None


def shard_sweep(overrides: list[str]) -> list[str]:
    """``montecarlo.shards=K`` in a multirun: the sweep over the K shards
    (``montecarlo.shard=range(0,K)``), unless the shards are named already."""
    values = {ov.partition("=")[0].lstrip("+~"): ov.partition("=")[2] for ov in overrides}
    shards = values.get("montecarlo.shards", "")
    if "montecarlo.shard" in values or not shards.isdigit() or int(shards) < 2:
        return []
    return [f"montecarlo.shard=range(0,{int(shards)})"]


def output_dir(base, multirun: bool) -> tuple[str, str, str]:
    """(config key, path, the override that hands Hydra that very path) of the
    run's (or sweep's) directory: decided once, before anything is written."""
    from omegaconf import OmegaConf

    from cpsmc.rundir import fit_name, hydra_value

    key = "hydra.sweep.dir" if multirun else "hydra.run.dir"
    path = fit_name(str(OmegaConf.select(base, key)))
    return key, path, f"{key}={hydra_value(path)}"


def claim_output_dir(key: str, path: str, multirun: bool) -> None:
    """Check and lock the directory :func:`output_dir` decided (:mod:`cpsmc.rundir`)
    before Hydra writes into it. A sweep directory may hold an earlier sweep's
    jobs (a re-run into it); a single run's may not hold a finished run."""
    from cpsmc.rundir import claim

    claim(path, key, refuse_finished=not multirun)


def console_main() -> None:
    """The ``cpsmc`` command: exactly ``python experiments/run.py``'s arguments,
    with the configs that ship inside the package."""
    import hydra

    from cpsmc.config import CONF_DIR, register
    from cpsmc.runner import run_job

    register()

    @hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
    def cpsmc_job(cfg):
        return run_job(cfg)

    main(cpsmc_job)
