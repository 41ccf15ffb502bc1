"""The config nodes of cpsmc's sweeper and launcher, registered where
Hydra's plugin scan imports them (as every ``hydra_plugins`` package does)."""

from dataclasses import dataclass
from typing import Dict, Optional

from hydra.core.config_store import ConfigStore


@dataclass
class CpsmcSweeperConf:
    """As Hydra's basic sweeper: ``params`` (key → comma-separated values or
    ``range(...)``) and ``max_batch_size`` (jobs per launch; null: all)."""

    _target_: str = "hydra_plugins.cpsmc_sweeper.cpsmc_sweeper.CpsmcSweeper"
    max_batch_size: Optional[int] = None
    params: Optional[Dict[str, str]] = None


@dataclass
class CpsmcLauncherConf:
    """As Hydra's basic launcher: the jobs one after another in this process."""

    _target_: str = "hydra_plugins.cpsmc_sweeper.cpsmc_sweeper.CpsmcLauncher"


ConfigStore.instance().store(group="hydra/sweeper", name="cpsmc", node=CpsmcSweeperConf, provider="cpsmc")
ConfigStore.instance().store(group="hydra/launcher", name="cpsmc", node=CpsmcLauncherConf, provider="cpsmc")
