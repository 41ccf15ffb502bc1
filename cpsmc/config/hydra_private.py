"""The one place cpsmc uses Hydra's private modules (``hydra._internal``).

The command line checks a config before Hydra runs it (:func:`cpsmc.app.cli.preflight`):
it must compose exactly as ``@hydra.main`` will, with the same primary
config directory, ``--config-dir``, ``--config-name``, search-path plugins
and run mode. Hydra's public ``compose`` API does not build that search path
nor take a run mode, so :class:`Composer` creates Hydra's main object as
``@hydra.main`` does. Nothing here assigns to Hydra's classes or modules.
Covered by ``tests/test_reliability.py::test_a_sweep_composes_each_job_once_and_writes_what_plain_hydra_writes``
(the compositions Hydra then makes match) and by every command-line test.
"""

from __future__ import annotations

import os
from cpsmc.common.resources import PACKAGE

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
        from hydra._internal.utils import create_config_search_path
        from hydra.core.config_search_path import SearchPathQuery
        from hydra.core.global_hydra import GlobalHydra

        from cpsmc.config.compose import CONF_DIR, register

        register()
        primary = flags.get("config_path")
        if primary is None:
            primary = str(CONF_DIR)
        elif not os.path.isabs(primary) and not primary.startswith("pkg://"):
            primary = os.path.join(str(PACKAGE), primary)  # as hydra.main does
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
