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
from hydra.types import RunMode

from cpsmc.app.prepare import montecarlo_controllers, resolved_job
from cpsmc.app.prepare import prepare as build
from cpsmc.common import settings
from cpsmc.config.explain import one_line
from cpsmc.config.hydra_private import Composer, hydra_reading
from cpsmc.config.typed import typed_config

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
ALLOWED_TARGETS = ("cpsmc.", "hydra._internal.", "hydra.core.", "hydra_plugins.cpsmc_sweeper.",
                   "hydra_plugins.hydra_joblib_launcher.",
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


def preflight(overrides: list[str], multirun: bool, flags: dict | None = None,
              claim: Callable | None = None, composer: Composer | None = None):
    """Compose and build every candidate config exactly as Hydra will (same
    config dir, name, search path, logging configs); raises on the first bad
    one. ``claim(base, multirun)``: the override that fixes the output
    directory (:func:`output_dir`), decided from the first composition.
    Returns (the composition of the fixed overrides, hydra.* included, whether
    the run is a multirun, the overrides to hand Hydra besides the user's: the
    claim's and, for a sweep, :func:`cpsmc_sweep_defaults`).

    A sweep of cpsmc's sweeper (the default of ``-m``) is only composed here
    with its fixed overrides: the sweeper composes and checks every job
    before the first one runs, and claims the sweep directory after that
    (``hydra_plugins/cpsmc_sweeper``). Any other sweeper's sweep (Optuna's)
    is checked here on candidates (each value of each sweep once) and
    composed by its launcher.

    ``composer``: the caller's (:class:`Composer` of the same ``flags``), left
    open for the run that follows (:func:`main`); otherwise one of its own."""
    from omegaconf import OmegaConf

    own = composer is None
    composer = composer or Composer(flags or {})
    try:
        # hydra.mode=MULTIRUN makes a sweep without -m (on the command line, or in
        # another primary config); asking Hydra costs a composition, so only then.
        maybe_mode = any(o.lstrip("+~").startswith("hydra.mode") for o in overrides) or \
            bool((flags or {}).get("config_name") or (flags or {}).get("config_dir"))
        if not multirun and maybe_mode and composer.mode(overrides) == RunMode.MULTIRUN:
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
        # (Hydra composes with these added; the task config and directories are
        # the same, and cpsmc's sweeper and launcher are allowed targets.)
        chosen = cpsmc_sweep_defaults(base, overrides) if multirun else []
        check_targets(OmegaConf.to_container(base, resolve=False))
        task = lambda cfg: OmegaConf.masked_copy(cfg, [key for key in cfg if key != "hydra"])  # noqa: E731
        job = task(base)  # (read, never changed, by the checks below)
        check_store(job)
        claimed = claim(base, multirun) if claim else None
        if not multirun:
            live = build(job, controllers=montecarlo_controllers(job, base.hydra)).config.live
            if live.enabled:  # a port in use refuses the run before its directory exists
                from cpsmc.io.live import check_free

                check_free(live.host, live.port)
            return base, False, [claimed] if claimed else []
        if cpsmc_sweeps(base, chosen):
            return base, True, chosen + ([claimed] if claimed else [])  # it composes and checks every job
        # hydra.* overrides do not change the task config, except the search
        # path (a tuned controller lives in its sweep directory).
        user = [o for o in overrides
                if not o.lstrip("+~").startswith("hydra") or o.startswith("hydra.searchpath=")]
        sweep_params = dict(base.hydra.sweeper.get("params") or {})
        memo = {}
        for cand in _candidates(user, sweep_params, composer.group_options):
            cfg = composer.compose(cand)
            check_targets(OmegaConf.to_container(cfg, resolve=False))
            build(task(cfg), controllers=montecarlo_controllers(task(cfg), cfg.hydra, memo))
        return base, True, chosen + ([claimed] if claimed else [])
    finally:
        if own:
            composer.close()


#: cpsmc's sweeper (hydra_plugins/cpsmc_sweeper), the default of ``-m``.
CPSMC_SWEEPER = "hydra_plugins.cpsmc_sweeper.cpsmc_sweeper.CpsmcSweeper"


def cpsmc_sweep_defaults(base, overrides: list[str]) -> list[str]:
    """The command line's default sweeper and launcher: where Hydra's default
    (``basic``) would run and the command line chose nothing (neither the
    group nor any ``hydra.sweeper.*`` key), and no config chose another (an
    experiment such as ``tune`` selects Optuna's), cpsmc's
    (``hydra/sweeper=cpsmc``, ``hydra/launcher=cpsmc``). A choice in the
    primary config's defaults list would beat an experiment's, so the
    command line makes it, after seeing what the config chose."""
    from cpsmc.config.compose import override_key

    typed = {override_key(o) for o in overrides}
    choices = base.hydra.runtime.choices

    def chosen(group: str) -> bool:  # by name, or by a _target_ (hydra.sweeper._target_=...)
        node = group.replace("/", ".")
        return group in typed or any(key == node or key.startswith(node + ".") for key in typed)

    return [f"{group}=cpsmc" for group in ("hydra/sweeper", "hydra/launcher")
            if choices.get(group) == "basic" and not chosen(group)]


def cpsmc_sweeps(base, added: list[str]) -> bool:
    """Whether cpsmc's sweeper runs this sweep: the config names it, or the
    command line adds it (:func:`cpsmc_sweep_defaults`)."""
    return "hydra/sweeper=cpsmc" in added or base.hydra.sweeper.get("_target_") == CPSMC_SWEEPER


def _reusable(config, controllers: Optional[dict]) -> bool:
    """With sweep.reuse=true, whether the results store holds this job's finished
    result (config: its typed config; controllers: its
    :func:`cpsmc.app.prepare.montecarlo_controllers`)."""
    if not config.sweep.reuse:
        return False
    from cpsmc.io.store import ResultStore, Unfileable, job_identity

    store = ResultStore.configured(config.sweep.store, os.getcwd())
    plain = resolved_job(config, controllers)
    try:
        return store.lookup(job_identity(plain)) is not None  # (an untrusted store verifies nothing)
    except Unfileable:
        return False


def check_job(cfg, memo: Optional[dict] = None) -> None:
    """One composed job (``hydra`` included) as the sweeper checks it before
    any job runs: only the project's targets, and it builds (a job whose
    result the results store holds was built from this very config and code).
    memo: the sweep's :func:`cpsmc.app.prepare.montecarlo_controllers` memo."""
    from omegaconf import OmegaConf

    check_targets(OmegaConf.to_container(cfg, resolve=False))
    task = OmegaConf.masked_copy(cfg, [key for key in cfg if key != "hydra"])
    check_store(task)  # a sweep value may name the store
    controllers = montecarlo_controllers(task, cfg.hydra, memo)
    config = typed_config(task)
    if not _reusable(config, controllers):
        build(config, controllers=controllers)


def refuse(exc: BaseException) -> None:
    """End the command for a bad config: one line on stderr, exit code 2
    (``CPSMC_DEBUG=1``: the traceback instead)."""
    if settings.debug():
        raise exc
    print(f"error: {one_line(exc)}", file=sys.stderr)
    sys.exit(2)


def check_store(cfg) -> None:
    """An explicitly named ``sweep.store`` that is not this user's private
    directory (:mod:`cpsmc.common.trust`) is refused; the default one is then only
    not used (the runner says so)."""
    from cpsmc.config.compose import SweepConfig
    from cpsmc.common.errors import ConfigError
    from cpsmc.io.store import ResultStore

    setting = cfg.get("sweep", {}).get("store") if cfg.get("sweep") else None
    if not setting or setting == SweepConfig.store:
        return
    store = ResultStore.configured(setting, os.getcwd())
    problem = store.problem()
    if problem is None and not store.root.exists():  # made when the first job is filed: it must be makeable
        parent = store.root.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not (parent.is_dir() and os.access(parent, os.W_OK | os.X_OK)):
            problem = f"{store.root} cannot be made ({parent} is not a directory this user may write)"
    if problem is not None:
        raise ConfigError(f"sweep.store: {problem}")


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


def main(hydra_entry: Callable[[], object], argv: list[str] | None = None,
         task: Callable | None = None) -> None:
    """Run ``hydra_entry`` (a ``@hydra.main`` function) after validating argv.
    ``task``: the function ``hydra_entry`` wraps; given, a single run starts
    from the preflight's own composition (:meth:`Composer.run`) and a sweep
    with Hydra's own multirun (:meth:`Composer.multirun`), instead of
    ``hydra_entry``, which composes once more only to read ``hydra.mode``
    (and, for a single run, once more to run it)."""
    from cpsmc.config.compose import expand_shorthands

    argv = expand_shorthands(sys.argv[1:] if argv is None else list(argv))
    overrides, multirun, info, flags = parse_argv(argv)
    extra = shard_sweep(overrides) if multirun else []
    argv, overrides = argv + extra, overrides + extra
    if info and not any(a in _HELP_FLAGS or a.split("=", 1)[0] in _HELP_FLAGS for a in argv):
        try:  # --cfg, --resolve, --info: the config must compose and resolve, said in one line
            check_composes(overrides, multirun, flags)
        except Exception as exc:
            if settings.debug():
                raise
            print(f"error: {one_line(exc)}", file=sys.stderr)
            sys.exit(2)
    composer, single = None, False
    if not info:
        try:
            decided = {}

            def decide(base, multirun):
                decided["dir"] = output_dir(base, multirun)
                return decided["dir"][2]

            if task is not None and "rerun" not in flags:
                check_reading(argv, overrides, multirun, flags)
                composer = Composer(flags)
            base, multirun, added = preflight(overrides, multirun, flags, claim=decide, composer=composer)
            if not (multirun and cpsmc_sweeps(base, added)):
                claim_output_dir(decided["dir"][0], decided["dir"][1], multirun)  # (the sweeper claims its own)
            argv, overrides = argv + added, overrides + added
            if composer is not None and base.hydra.verbose:  # Hydra's debug output comes with its own compositions
                composer.close()
                composer = None
            single = composer is not None and not multirun and base.hydra.mode != RunMode.MULTIRUN
        except BaseException as exc:
            if composer is not None:
                composer.close()
            if not isinstance(exc, Exception):
                raise
            refuse(exc)  # one line, no traceback: every config error lands here
    sys.argv = [sys.argv[0], *argv]  # what the @hydra.main entry parses
    from cpsmc.common import outcome, stopping
    outcome.reset()
    try:
        with stopping.handling():  # a signal stops the run or the sweep, never mid-write
            if single:
                composer.run(base, decided["dir"][1], task)  # the directory output_dir decided
            elif composer is not None:  # -m, or a config whose hydra.mode is MULTIRUN
                composer.multirun(overrides, task, base.hydra.mode)
            else:
                hydra_entry()
    finally:
        if composer is not None:
            composer.close()
    status = stopping.exit_status()
    if status is not None:
        print(f"stopped by {stopping.received()}", file=sys.stderr)
        sys.exit(status)
    if outcome.exit_status() is not None:  # a sweep that ran but failed (said where it failed)
        sys.exit(outcome.exit_status())


def check_reading(argv: list[str], overrides: list[str], multirun: bool, flags: dict) -> None:
    """The command line means to cpsmc what it means to ``@hydra.main``: its
    parser refuses an unknown flag (usage, exit code 2); a flag it reads
    otherwise than :func:`parse_argv` (an abbreviation: ``--multi`` for
    ``--multirun``), or ``--run`` with ``--multirun``, is refused in one line."""
    args = hydra_reading(argv)
    if args.run and args.multirun:
        raise ValueError("--run, --multirun: give one of them")
    theirs = (bool(args.multirun), args.config_name, args.config_path, args.config_dir, list(args.overrides))
    ours = (multirun, flags.get("config_name"), flags.get("config_path"), flags.get("config_dir"), list(overrides))
    info = (args.help, args.hydra_help, args.cfg, args.info, args.shell_completion, args.experimental_rerun)
    if theirs != ours or any(info):
        raise ValueError("command line: Hydra reads a flag of it otherwise than cpsmc (an abbreviated flag, "
                         "such as --multi?): write each flag in full, as --help lists them")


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

    from cpsmc.io.rundir import fit_name, hydra_value

    key = "hydra.sweep.dir" if multirun else "hydra.run.dir"
    path = fit_name(str(OmegaConf.select(base, key)))
    return key, path, f"{key}={hydra_value(path)}"


def claim_output_dir(key: str, path: str, multirun: bool) -> None:
    """Check and lock the directory :func:`output_dir` decided (:mod:`cpsmc.io.rundir`)
    before Hydra writes into it. A sweep directory may hold an earlier sweep's
    jobs (a re-run into it); a single run's may not hold a finished run."""
    from cpsmc.io.rundir import claim

    claim(path, key, refuse_finished=not multirun)


def console_main() -> None:
    """The ``cpsmc`` command: exactly ``python experiments/run.py``'s arguments,
    with the configs that ship inside the package."""
    import hydra

    from cpsmc.config.compose import CONF_DIR, register
    from cpsmc.app.runner import run_job

    register()

    @hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
    def cpsmc_job(cfg):
        return run_job(cfg)

    main(cpsmc_job, task=run_job)
