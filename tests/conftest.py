import numpy as np
import pytest

from cpsmc.build import build
from cpsmc.config import compose


def run_config(*overrides):
    """Build and run the experiment for these overrides; returns (experiment, result)."""
    exp = build(compose(list(overrides)))
    return exp, exp.run()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
