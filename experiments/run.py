"""Run one experiment, or a sweep with -m. See README.md.

    python experiments/run.py                                   # defaults: ASTA, nominal, printed model
    python experiments/run.py controller=asta scenario=uncertainty
    python experiments/run.py -m experiment=table1              # the paper's Table 1
"""

import hydra
from omegaconf import DictConfig

from cpsmc.cli import main as cli_main
from cpsmc.config import register
from cpsmc.runner import run_job

register()


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> float:
    return run_job(cfg)


if __name__ == "__main__":
    cli_main(main)
