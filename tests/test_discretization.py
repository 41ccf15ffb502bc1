"""experiment=discretization: the study's files, and slopes that hold the
theory (|σ| = O(Ts^r), Levant) for the laws that reach sliding."""

import csv

import numpy as np
import pytest
from numpy.testing import assert_allclose

from cpsmc.studies.discretization import fit_slope
from tests.conftest import shared_run
from tests.test_cli import run_cli


def test_the_fit_recovers_a_known_power_law():
    ts = np.logspace(-4, -2, 9)
    rng = np.random.default_rng(0)
    fit = fit_slope(ts, 3.0 * ts ** 2 * np.exp(rng.normal(0, 0.05, ts.size)))
    assert fit["low"] <= 2.0 <= fit["high"] and fit["high"] - fit["low"] < 0.2
    assert_allclose(np.exp(fit["intercept"]), 3.0, rtol=0.3)


def test_the_study_end_to_end(tmp_path_factory):
    """The whole study, as docs/studies.md quotes it (the run tests/test_docs.py checks)."""
    sweep = shared_run(tmp_path_factory, "-m", "experiment=discretization")
    rows = list(csv.DictReader(open(sweep / "discretization.csv")))
    assert len(rows) == 45 and all(r["status"] == "ok" and float(r["sigma_ss"]) > 0 for r in rows)
    assert {r["delay"] for r in rows} == {"0"}
    slopes = {r["controller"]: r for r in csv.DictReader(open(sweep / "slopes.csv"))}
    assert set(slopes) == {"fosmc", "sta", "asta", "fosmc_bl", "twisting"}
    # First-order sliding: slope about 1; second-order (twisting, STA): about 2.
    assert float(slopes["fosmc"]["low"]) <= 1.0 <= float(slopes["fosmc"]["high"])
    for law in ("twisting", "sta"):
        assert float(slopes[law]["low"]) <= 2.0 <= float(slopes[law]["high"])
    assert slopes["fosmc"]["agrees"] == slopes["twisting"]["agrees"] == slopes["sta"]["agrees"] == "True"
    text = (sweep / "slopes.md").read_text()
    assert "agrees with r = 2" in text
    # One rule for every law (the interval against r), and where the periods fitted decide it, said:
    # ASTA misses r = 2 over all nine periods and holds it over most five in a row.
    assert "| asta | 0 | 0 | 2 | 9 of 9 |" in text and "steeper than r = 2" in text
    assert "asta: the verdict depends on which periods are fitted. Of the 5 fits over 5 neighbouring periods " \
           "(of those that stayed up), 4 hold r = 2" in text  # as docs/studies.md says
    said = [line.split(":")[0] for line in text.splitlines() if ": the verdict depends on" in line]
    assert said == ["asta"], said
    assert (sweep / "fig_discretization.png").stat().st_size > 10_000


@pytest.mark.parametrize("override, column, values, worse_at", [
    # A period of delay in the loop costs accuracy at every Ts.
    ("hal.latency_periods=0,1", "delay", ("0", "1"), ("0.001", "0.003", "0.01")),
    # Behind a 5 ms lag the switching is a slower limit cycle, and sliding less accurate.
    ("hal.lag_s=0,0.005", "lag", ("0.0", "0.005"), ("0.001", "0.003")),
])
def test_a_delay_or_an_actuator_lag_is_one_more_axis(tmp_path, override, column, values, worse_at):
    sweep = tmp_path / "sweep"
    proc = run_cli("-m", "experiment=discretization", "controller=fosmc", "controller.Ts=1e-3,3e-3,1e-2",
                   "duration=3", override, f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    slopes = list(csv.DictReader(open(sweep / "slopes.csv")))
    assert [(r["controller"], r[column]) for r in slopes] == [("fosmc", v) for v in values]
    rows = {(r[column], r["Ts"]): float(r["sigma_ss"]) for r in csv.DictReader(open(sweep / "discretization.csv"))}
    assert all(rows[(values[1], ts)] > rows[(values[0], ts)] for ts in worse_at)


def test_a_missed_slope_is_explained_from_what_was_measured():
    from cpsmc.studies.discretization import why_not

    entry = {"controller": "asta", "theory": 2, "slope": 2.11, "local_low": 1.65, "local_high": 2.53,
             "alpha_end_low": 0.236, "alpha_end_high": 0.25}
    text = why_not(entry)
    assert "[1.65, 2.53], which holds r = 2" in text and "α ends in [0.236, 0.25]" in text
    assert "which holds" not in why_not({**entry, "local_low": 2.05})  # the local slopes miss it too
