"""experiment=discretization: the study's files, and slopes that hold the
theory (|σ| = O(Ts^r), Levant) for the laws that reach sliding."""

import csv

import numpy as np
from numpy.testing import assert_allclose

from cpsmc.discretization import fit_slope
from tests.test_cli import run_cli


def test_the_fit_recovers_a_known_power_law():
    ts = np.logspace(-4, -2, 9)
    rng = np.random.default_rng(0)
    fit = fit_slope(ts, 3.0 * ts ** 2 * np.exp(rng.normal(0, 0.05, ts.size)))
    assert fit["low"] <= 2.0 <= fit["high"] and fit["high"] - fit["low"] < 0.2
    assert_allclose(np.exp(fit["intercept"]), 3.0, rtol=0.3)


def test_a_small_study_end_to_end(tmp_path):
    sweep = tmp_path / "sweep"
    proc = run_cli("-m", "experiment=discretization", "controller=fosmc,twisting",
                   "controller.Ts=1e-4,1e-3,3e-3,1e-2", "duration=3", f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader(open(sweep / "discretization.csv")))
    assert len(rows) == 8 and all(r["status"] == "ok" and float(r["sigma_ss"]) > 0 for r in rows)
    assert {r["delay"] for r in rows} == {"0"}
    slopes = {r["controller"]: r for r in csv.DictReader(open(sweep / "slopes.csv"))}
    # First-order sliding: slope about 1; second-order (twisting): about 2.
    assert float(slopes["fosmc"]["low"]) <= 1.0 <= float(slopes["fosmc"]["high"])
    assert float(slopes["twisting"]["low"]) <= 2.0 <= float(slopes["twisting"]["high"])
    assert slopes["fosmc"]["agrees"] == slopes["twisting"]["agrees"] == "True"
    assert "agrees with r = 2" in (sweep / "slopes.md").read_text()
    assert (sweep / "fig_discretization.png").stat().st_size > 10_000


def test_an_input_delay_is_one_more_axis(tmp_path):
    sweep = tmp_path / "sweep"
    proc = run_cli("-m", "experiment=discretization", "controller=fosmc", "controller.Ts=1e-3,3e-3,1e-2",
                   "duration=3", "hal.latency_periods=0,1", f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    slopes = list(csv.DictReader(open(sweep / "slopes.csv")))
    assert [(r["controller"], r["delay"]) for r in slopes] == [("fosmc", "0"), ("fosmc", "1")]
    rows = {(r["delay"], r["Ts"]): float(r["sigma_ss"]) for r in csv.DictReader(open(sweep / "discretization.csv"))}
    # A period of delay in the loop costs accuracy at every Ts.
    assert all(rows[("1", ts)] > rows[("0", ts)] for ts in ("0.001", "0.003", "0.01"))
