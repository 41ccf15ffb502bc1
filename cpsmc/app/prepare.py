"""Everything a config is checked against before anything runs, in one call."""

from __future__ import annotations

import copy
import dataclasses
from typing import Optional

from cpsmc.config.build import ConfigError, Experiment, build

#: Override keys that choose or change the run's own controller (and its gains):
#: left out when another controller of a Monte Carlo is composed.
_CONTROLLER_KEYS = ("controller", "gains", "study_gains")


def prepare(cfg, controllers: Optional[dict] = None) -> Experiment:
    """Build (and so validate) the experiment; for experiment=montecarlo also
    its draws and controllers (:func:`cpsmc.studies.montecarlo.check`).

    controllers: :func:`montecarlo_controllers` of this job (None: composed
    from cpsmc's own ``conf/``)."""
    exp = build(cfg, controllers=controllers)
    if exp.config.montecarlo is not None:
        from cpsmc.studies.montecarlo import check

        check(exp)
    return exp


def montecarlo_controllers(cfg, hydra, memo: Optional[dict] = None) -> Optional[dict]:
    """None for a config that is no Monte Carlo; else name → the typed
    controller section (:func:`cpsmc.config.typed.typed_config`) of every
    controller in ``montecarlo.controllers`` other than the run's own, as
    ``controller=<name>`` composes it with the job's other overrides (but its
    shard, ``montecarlo.shard``, which no controller reads), on the job's own
    search path (``--config-dir``, ``hydra.searchpath``: a user's
    ``gains/<name>_<plant>.yaml`` or ``study_gains`` file is that
    controller's, as in a run of it).

    cfg: the job's config (resolved here); hydra: its ``hydra`` node (its
    overrides and config name). Composed with Hydra's public compose API,
    which uses the running application's search path, so only inside one (the
    command line's preflight, a sweeper, a job). memo: compositions already
    made, keyed by everything a composition reads but the files (the config
    name and the overrides), for the jobs of one sweep checked one after
    another (its shards differ only in ``montecarlo.shard``). Each
    composition goes through the process's :data:`cpsmc.config.compose.MEMO`
    (keyed by the files too): the run after its preflight, and a sweep's
    jobs after its check, have each controller from it while the files it
    read are unchanged (a ``hydra.searchpath`` source is not remembered:
    composed each time)."""
    from hydra import compose as hydra_compose
    from hydra.core.global_hydra import GlobalHydra

    from cpsmc.config.compose import MEMO, override_key
    from cpsmc.config.typed import typed_config
    from cpsmc.config.explain import one_line
    from cpsmc.controllers import CONTROLLERS

    def chooses_controller(override: str) -> bool:
        key = override_key(override)
        return key.split("@")[0].split(".")[0].split("/")[0] in _CONTROLLER_KEYS or key == "montecarlo.shard"

    if cfg.get("montecarlo") is None:  # (before resolving: a config that does not resolve is build's to name)
        return None
    if not GlobalHydra.instance().is_initialized():  # (cpsmc's own conf/ would give other gains, silently)
        raise RuntimeError("a Monte Carlo's controllers are composed inside a Hydra application (its search path)")
    config = typed_config(cfg)
    overrides = [o for o in hydra["overrides"]["task"] if not chooses_controller(o)]
    overrides += [o for o in hydra["overrides"]["hydra"] if override_key(o) == "hydra.searchpath"]
    config_name = hydra["job"]["config_name"] or "config"
    memo = {} if memo is None else memo
    out = {}
    for name in config.montecarlo.controllers:
        if name == config.controller.name or name in out:
            continue  # (the run's own is cfg's; a name twice is refused by the check)
        if name not in CONTROLLERS:
            raise ConfigError(f"montecarlo.controllers: must be one of {CONTROLLERS.names()}, got {name!r}")
        chosen = (config_name, *overrides, f"controller={name}")
        if chosen not in memo:
            try:
                memo[chosen] = typed_config(MEMO.compose(config_name, list(chosen[1:]), lambda: hydra_compose(
                    config_name=config_name, overrides=list(chosen[1:]), return_hydra_config=True))).controller
            except Exception as exc:
                raise ConfigError(f"montecarlo.controllers: {name}: {one_line(exc)}") from None
        out[name] = copy.deepcopy(memo[chosen])  # (each job's own: nothing it changes reaches another)
    return out


def resolved_job(cfg, controllers: Optional[dict]) -> dict:
    """The job's resolved config (``cfg``: composed, or typed) as its identity
    hashes it and its results store entry keeps it: with ``montecarlo.controller_configs``, each other
    controller's section (:func:`montecarlo_controllers`) as a mapping."""
    from cpsmc.config.typed import to_dict

    plain = to_dict(cfg)
    if controllers is not None:
        plain["montecarlo"]["controller_configs"] = {name: dataclasses.asdict(section)
                                                     for name, section in controllers.items()}
    return plain


__all__ = ["montecarlo_controllers", "prepare", "resolved_job"]
