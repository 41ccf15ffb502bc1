"""python -m cpsmc.identify: the lanes it runs are the single runs, its fits
recover what they are built to, and what the package and docs/paper.md say
is what today's code computes."""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from cpsmc.analysis.report import identified
from cpsmc.studies import identify
from tests.conftest import module_in_process, shared_run
from cpsmc.core.scenarios import scenario_of
from cpsmc.numerics import kernels

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def asta_loops():
    return identify.Table1Loops("asta")


def test_a_lane_with_union_segments_is_the_single_run(asta_loops):
    from cpsmc.app.api import run

    # Two lanes whose events differ: the shared segment starts are the union of both.
    lanes = [scenario_of("uncertainty", {"masses": "cart", "factor": 1.4, "start_s": 2.0}),
             scenario_of("disturbance", {"amplitude_N": -8.0, "duration_s": 0.02, "start_s": 1.0})]
    batch = asta_loops.run(lanes)
    singles = [run("asta", "uncertainty", ["experiment=table1", "scenario.masses=cart", "scenario.factor=1.4",
                                           "scenario.start_s=2.0"]),
               run("asta", "disturbance", ["experiment=table1", "scenario.amplitude_N=-8.0",
                                           "scenario.duration_s=0.02", "scenario.start_s=1.0"])]
    for i, single in enumerate(singles):
        for m in identify.METRICS:
            assert_allclose(batch[m][i], single.metrics[m], rtol=1e-12)


def test_the_energy_fit_prefers_the_table_s_own_scale_and_judges_on_sta_and_asta():
    rng = np.random.default_rng(1)
    keys = [(c, s) for c in identify.CONTROLLERS for s in identify.SCENARIOS]
    printed = {k: float(v) for k, v in zip(keys, rng.uniform(1, 8, len(keys)))}
    ours = {k: {"proportional": 0.3 * printed[k],  # fits with a free scale only
                "in_units_of_100": printed[k] * 100 * (1 + 0.01 * rng.uniform(-1, 1)),  # the table's ×100
                "noisy": printed[k] * rng.uniform(0.5, 2.0)} for k in keys}
    for k in keys:
        if k[0] == "fosmc":  # FOSMC's rows say nothing of the unit: wildly off for every candidate
            ours[k] = {name: 50 * v for name, v in ours[k].items()}
    fits = identify.fit_energy(ours, printed, 100.0)
    assert [f["candidate"] for f in fits] == ["in_units_of_100", "proportional", "noisy"]
    first, second, third = fits
    assert first["fit"] == "fixed" and first["reading"] == "printed × 100" and first["scale"] == 0.01
    assert first["sta_asta_max_error"] <= 0.01 and first["fixed"]["printed ÷ 100"] > 0.99
    assert second["fit"] == "free" and second["sta_asta_max_error"] < 1e-12
    assert_allclose(second["scale"], 1 / 0.3, rtol=1e-12)
    assert_allclose(second["as_printed"], 0.003, rtol=1e-12)
    assert third["fit"] is None and third["free"]["sta_asta_max_error"] > 0.05
    assert_allclose(second["fosmc_max_error"], 49, rtol=1e-12)  # FOSMC predicted 50 times what it printed


def test_the_scenario_fit_recovers_sizes_it_is_given(asta_loops):
    # Targets made by our own loop at a known pulse (a point of the coarse grid):
    # the fit must land on it, with nothing left over.
    truth = {"amplitude_N": 10.0, "duration_s": 0.1, "start_s": 1.0}
    loops = {"asta": asta_loops}
    nominal = {"asta": {m: float(v[0]) for m, v in asta_loops.run([scenario_of("uncertainty", {
        "factor": 1.0, "start_s": 0.0})]).items() if m in identify.METRICS}}
    made = asta_loops.run([scenario_of("disturbance", truth)])
    target = {"asta": {m: 100 * (float(made[m][0]) / nominal["asta"][m] - 1) for m in identify.METRICS}}
    fit = identify.fit_scenario(loops, "disturbance", nominal, target, quick=True, progress=False)
    assert fit["joint"]["values"] == pytest.approx(truth)
    assert fit["joint"]["total"] < 1e-12


def test_the_command_writes_its_files(tmp_path):
    proc = run_cli_module("--quick", "--out", str(tmp_path / "id"))
    assert proc.returncode == 0, proc.stderr
    result = json.loads((tmp_path / "id" / "identified.json").read_text())
    assert set(result) >= {"energy", "scenarios", "fosmc", "identified_rows", "default_rows"}
    text = (tmp_path / "id" / "identify.md").read_text()
    for heading in ("### Energy normalisation", "### The uncertainty scenario", "### The disturbance scenario",
                    "### FOSMC's row"):
        assert heading in text
    widened = result["fosmc"]["widened"]
    assert widened["settings"] == 16 and widened["evaluated"] == 4 * widened["stayed_up"]  # 2 surfaces x 2 x0
    assert widened["axes"]["u_eq"] == ["on", "off"]  # x 2 switching functions x the equivalent control
    assert widened["closest"] == sorted(widened["closest"], key=lambda r: r["distance"])
    assert "Widened, at the paper's h, Ts and dt" in text and "The paper against itself." in text
    assert "the equivalent control on or off" in text


def test_a_lane_without_the_equivalent_control_drives_with_the_switching_term_alone():
    """The widened search's u_eq axis: off is another run (u = u_sw / b), on is
    the law as every engine runs it (its lane equals Table 1's FOSMC run)."""
    search = identify.widened_search(quick=True, progress=False)
    on = {(r["surface"], r["x0"], r["switch"]): r for r in search["rows"] if r["u_eq"] == "on"}
    off = {(r["surface"], r["x0"], r["switch"]): r for r in search["rows"] if r["u_eq"] == "off"}
    assert on.keys() == off.keys() and len(on) == 8
    assert all(on[k]["θ"] != off[k]["θ"] for k in on)
    loop = identify.Table1Loops("fosmc")
    plain = loop.run([identify.Scenario("nominal")], log=True)
    first = on[("printed c (3.1)", "θ0 = 0.1", "sign")]
    assert first["θ"] == identify.log_metrics(plain["logs"][0], loop.exp.controller.Ts, 0.005)["θ"]


def test_the_error_signals_of_a_log_are_the_run_s_metrics():
    """θ's ISE and IAE from the per-period log (the rectangle rule at Ts) are the
    run's own metrics to 0.1 %, and its settling time is when |θ| last left the band."""
    loop = identify.Table1Loops("fosmc")
    r = loop.run([identify.Scenario("nominal")], log=True)
    m = identify.log_metrics(r["logs"][0], loop.exp.controller.Ts, 0.005)
    assert_allclose(m["θ"]["ise"], r["ise"][0], rtol=1e-3)
    assert_allclose(m["θ"]["iae"], r["iae"][0], rtol=1e-3)
    log = r["logs"][0]
    after = log[:, kernels.L_T] >= m["settle_s"]
    assert np.all(np.abs(log[after, kernels.L_THETA]) <= 0.005) and abs(log[~after, kernels.L_THETA][-1]) > 0.005


def run_cli_module(*args):
    return module_in_process("cpsmc.studies.identify", *args, cwd=ROOT)


def test_the_installed_identification_is_todays_code():
    """cpsmc/data/identified.json (what the Table 1 report quotes) and
    docs/paper.md §6 come from python -m cpsmc.identify --install: its runs
    (our defaults and the identified scenarios) are what today's code gives,
    and the docs' text is its markdown."""
    found = identified()
    assert found is not None and not found["quick"]
    for name in identify.CONTROLLERS:
        loop = identify.Table1Loops(name)
        joint = {k: found["scenarios"][k]["joint"]["values"] for k in ("uncertainty", "disturbance")}
        runs = loop.run([identify.Scenario("nominal"), scenario_of("uncertainty", joint["uncertainty"]),
                         scenario_of("disturbance", joint["disturbance"])]
                        + [identify.default_scenario(s) for s in identify.SCENARIOS])
        for j, s in enumerate(identify.SCENARIOS):
            for m in identify.METRICS:
                assert_allclose(runs[m][j], found["identified_rows"][f"{name}/{s}"][m], rtol=1e-9)
                assert_allclose(runs[m][3 + j], found["default_rows"][f"{name}/{s}"][m], rtol=1e-9)
    doc = (ROOT / "docs" / "paper.md").read_text()
    block = doc.split(identify.DOC_START + "\n", 1)[1].split(identify.DOC_END, 1)[0]
    assert block == identify.markdown(found), "docs/paper.md §6 drifted: python -m cpsmc.identify --install"


def test_the_table1_report_shows_the_identified_columns(tmp_path_factory):
    sweep = shared_run(tmp_path_factory, "-m", "experiment=table1")
    found = identified()
    rows = list(csv.DictReader(open(sweep / "table.csv")))
    chosen = found["energy"]["chosen"]
    for r in rows:
        assert math.isclose(float(r["energy_ratio_identified"]),
                            chosen["ratio"][f"{r['controller']}/{r['scenario']}"], rel_tol=1e-12)
    assert "ratio, identified" in (sweep / "table.md").read_text()
    claims = (sweep / "claims.md").read_text()
    assert "under the identified scenarios |" in claims
    rows = found["identified_rows"]
    change = 100 * (rows["fosmc/disturbance"]["iae"] / rows["fosmc/nominal"]["iae"] - 1)
    line = next(x for x in claims.splitlines() if x.startswith("| Disturbance raises FOSMC's IAE"))
    assert line.split(" | ")[-1].startswith(f"{change:+.1f} %")  # the identified column: its runs' change
