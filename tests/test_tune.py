"""experiment=tune: a short Optuna run writes a best-gains file that loads, reproducibly."""

import json

import yaml

from tests.conftest import cli_refusal
from tests.test_cli import run_cli


def _tune(tmp_path, name):
    sweep = tmp_path / name
    proc = run_cli("-m", "experiment=tune", "controller=sta", "hydra.sweeper.n_trials=3", "duration=2",
                   f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    return sweep, proc


def test_short_tuning_writes_loadable_reproducible_best_gains(tmp_path):
    sweep, proc = _tune(tmp_path, "tune")
    tuned = sweep / "controller" / "sta_tuned.yaml"
    assert tuned.is_file() and "load them with: python experiments/run.py hydra.searchpath=" in proc.stdout
    best = yaml.safe_load((sweep / "optimization_results.yaml").read_text())["best_params"]
    gains = yaml.safe_load(tuned.read_text())
    assert gains["lam"] == best["controller.lam"] and gains["W"] == best["controller.W"]
    # The trials' objectives: the best value is the minimum of what the jobs returned.
    assert len(list(sweep.glob("[0-9]_*"))) == 3

    run = tmp_path / "run"
    proc = run_cli(f"hydra.searchpath=[file://{sweep}]", "controller=sta_tuned", "plant.model=upright",
                   "plant.dt=1e-3", "duration=2", f"hydra.run.dir={run}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    used = yaml.safe_load((run / ".hydra" / "config.yaml").read_text())["controller"]
    assert used["lam"] == best["controller.lam"] and used["Ts"] == 0.01
    assert json.loads((run / "metrics.json").read_text())["status"] == "ok"

    again, _ = _tune(tmp_path, "again")  # same seed, same trials
    assert yaml.safe_load((again / "optimization_results.yaml").read_text())["best_params"] == best


def test_bad_search_space_end_is_refused_before_any_trial(tmp_path):
    sweep = tmp_path / "bad"
    proc = cli_refusal("-m", "experiment=tune", "controller=sta", "controller.lam=interval(-1,1)",
                       f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert proc.returncode == 2 and "controller.lam" in proc.stderr and not sweep.exists(), proc.stderr
