"""The same sweep through every launcher gives the same table."""

import pytest

from tests.test_cli import run_cli, sweep_table

# Two jobs: the launchers compared here (joblib, submitit) run each job in another process.
SWEEP = ["-m", "controller=sta,asta", "scenario=disturbance", "duration=4"]


@pytest.fixture(scope="module")
def basic_table(tmp_path_factory):
    return sweep_table(tmp_path_factory.mktemp("basic"), *SWEEP)


@pytest.mark.parametrize("launcher,extra", [
    ("local_parallel", ["hydra.launcher.n_jobs=2"]),
    ("submitit_local", ["hydra.launcher.timeout_min=5"]),
])
def test_sweep_table_is_the_same_whatever_the_launcher(tmp_path, basic_table, launcher, extra):
    proc = run_cli(*SWEEP, f"hydra/launcher={launcher}", *extra, f"hydra.sweep.dir={tmp_path / 'sweep'}",
                   cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    table = (tmp_path / "sweep" / "table.csv").read_text()
    assert table.count("\n") == 3  # header + 2 jobs
    assert table == basic_table
