"""Command-line front door: validate the overrides, then hand over to Hydra.

Before Hydra creates any output directory, :func:`preflight` composes the
config for the given overrides (each value of each sweep, for ``-m``) and
builds the experiment, so a bad input ends with one line naming the key,
exit code 2, and nothing written. ``CPSMC_DEBUG=1`` shows the traceback.
"""

from __future__ import annotations

import os
import sys
from typing import Callable, Iterable

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import IntervalSweep

from cpsmc.prepare import prepare as build
from cpsmc.errors import one_line

# Hydra flags after which no run happens (help, printing the config, ...).
_INFO_FLAGS = {"--help", "-h", "--hydra-help", "--version", "--cfg", "-c", "--info", "-i",
               "--shell-completion", "-sc", "--resolve", "--package", "-p"}
_FLAGS_WITH_VALUE = {"--config-path", "-cp", "--config-name", "-cn", "--config-dir", "-cd",
                     "--experimental-rerun"}


def split_argv(argv: Iterable[str]) -> tuple[list[str], bool, bool]:
    """(overrides, multirun, info_only) from the command line."""
    overrides, multirun, info = [], False, False
    skip = False
    for arg in argv:
        if skip:
            skip = False
            continue
        if arg in ("-m", "--multirun"):
            multirun = True
        elif arg in _INFO_FLAGS or arg.split("=", 1)[0] in _INFO_FLAGS:
            info = True
        elif arg in _FLAGS_WITH_VALUE:
            skip = True
        elif arg.startswith("-"):
            continue
        else:
            overrides.append(arg)
    return overrides, multirun, info


def _sweep_values(ov) -> list[str]:
    """The values to validate of one sweep: each choice or range value, or an
    interval's two ends (what an optimiser such as Optuna may reach)."""
    value = ov.value()
    if isinstance(value, IntervalSweep):
        return [str(value.start), str(value.end)]
    return list(ov.sweep_string_iterator())


def _candidates(overrides: list[str], sweep_params: dict) -> list[list[str]]:
    """Override lists to validate: each value of each sweep, the rest at their first value."""
    parser = OverridesParser.create()
    parsed = parser.parse_overrides(overrides)
    axes: list[tuple[str, list[str]]] = []
    for text, ov in zip(overrides, parsed):
        if ov.is_sweep_override():
            axes.append((ov.get_key_element(), _sweep_values(ov)))
        else:
            axes.append((None, [text]))  # type: ignore[arg-type]
    given = {key for key, _ in axes if key}
    for key, spec in (sweep_params or {}).items():
        if key in given:
            continue
        ov = parser.parse_override(f"{key}={spec}")
        values = _sweep_values(ov) if ov.is_sweep_override() else [str(spec)]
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


def check_targets(node, path: str = "") -> None:
    """Refuse any ``_target_`` outside :data:`ALLOWED_TARGETS`, anywhere in the config."""
    if isinstance(node, dict):
        for key, value in node.items():
            where = f"{path}.{key}" if path else str(key)
            if key == "_target_" and not (isinstance(value, str) and value.startswith(ALLOWED_TARGETS)):
                raise ValueError(f"{where}: {value!r} is not a target cpsmc instantiates "
                                 f"(allowed: {', '.join(p.rstrip('.') for p in ALLOWED_TARGETS)})")
            check_targets(value, where)
    elif isinstance(node, list):
        for i, value in enumerate(node):
            check_targets(value, f"{path}[{i}]")


def preflight(overrides: list[str], multirun: bool):
    """Compose and build every candidate config; raises on the first bad one.
    Returns the composition of the fixed overrides (hydra.* included)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from cpsmc.config import CONF_DIR, register

    register()
    fixed = overrides
    if multirun:
        parsed = OverridesParser.create().parse_overrides(overrides)
        fixed = [text for text, ov in zip(overrides, parsed) if not ov.is_sweep_override()]
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        # One composition with every fixed override, hydra.* included: it is
        # what Hydra will instantiate from, and what a single run builds.
        base = compose(config_name="config", overrides=fixed, return_hydra_config=True)
        check_targets(OmegaConf.to_container(base, resolve=False))
        if not multirun:
            build(OmegaConf.masked_copy(base, [key for key in base if key != "hydra"]))
            return base
        # hydra.* overrides do not change the task config, except the search
        # path (a tuned controller lives in its sweep directory).
        user = [o for o in overrides
                if not o.lstrip("+~").startswith("hydra") or o.startswith("hydra.searchpath=")]
        sweep_params = dict(base.hydra.sweeper.get("params") or {})
        for cand in _candidates(user, sweep_params):
            build(compose(config_name="config", overrides=cand))
        return base


def main(hydra_entry: Callable[[], object], argv: list[str] | None = None) -> None:
    """Run ``hydra_entry`` (a ``@hydra.main`` function) after validating argv."""
    argv = sys.argv[1:] if argv is None else list(argv)
    overrides, multirun, info = split_argv(argv)
    if not info:
        try:
            base = preflight(overrides, multirun)
            argv = argv + [claim_output_dir(base, multirun)]
        except Exception as exc:  # one line, no traceback: every config error lands here
            if os.environ.get("CPSMC_DEBUG"):
                raise
            print(f"error: {one_line(exc)}", file=sys.stderr)
            sys.exit(2)
    sys.argv = [sys.argv[0], *argv]  # what the @hydra.main entry parses
    hydra_entry()


def claim_output_dir(base, multirun: bool) -> str:
    """Decide, check and lock the run's (or sweep's) directory before Hydra
    writes into it (:mod:`cpsmc.rundir`); returns the override that hands
    Hydra that very directory."""
    from omegaconf import OmegaConf

    from cpsmc.rundir import claim, fit_name, hydra_value

    key = "hydra.sweep.dir" if multirun else "hydra.run.dir"
    path = fit_name(str(OmegaConf.select(base, key)))
    # A sweep directory may hold an earlier sweep's jobs (a re-run into it); a
    # single run's may not hold a finished run.
    claim(path, key, refuse_finished=not multirun)
    return f"{key}={hydra_value(path)}"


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
