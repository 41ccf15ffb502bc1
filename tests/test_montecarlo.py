"""experiment=montecarlo as a user runs it: every output, seeded, one-line errors."""

import csv
import json

from cpsmc.config.build import to_dict
from cpsmc.config.compose import compose
from cpsmc.studies.montecarlo import run_montecarlo
from tests.conftest import cli_refusal
from tests.test_cli import run_cli


def _run(tmp_path, *overrides, name="mc"):
    out = tmp_path / name
    proc = run_cli("experiment=montecarlo", "montecarlo.n=50", "duration=4", *overrides,
                   f"hydra.run.dir={out}", cwd=tmp_path)
    return out, proc


def _config(*overrides):
    return to_dict(compose(["experiment=montecarlo", "montecarlo.n=50", "duration=4", *overrides]))


def test_small_montecarlo_writes_all_outputs_reproducibly(tmp_path):
    out, proc = _run(tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "montecarlo: 50 draws x 3 controllers" in proc.stdout
    assert "50/50 draws" in proc.stderr  # the progress display
    rows = list(csv.DictReader(open(out / "draws.csv")))
    assert len(rows) == 150 and {r["controller"] for r in rows} == {"fosmc", "sta", "asta"}
    # Every controller ran on the same draws.
    by_ctrl = {c: [r["theta0"] for r in rows if r["controller"] == c] for c in ("fosmc", "sta", "asta")}
    assert by_ctrl["fosmc"] == by_ctrl["sta"] == by_ctrl["asta"]
    summary = list(csv.DictReader(open(out / "summary.csv")))
    assert [r["controller"] for r in summary] == ["fosmc", "sta", "asta"]
    assert all(0.0 <= float(r["stayed_up"]) <= 1.0 for r in summary)
    assert "stayed up" in (out / "summary.md").read_text()
    for png in ("hist.png", "stability_map.png"):
        assert (out / png).stat().st_size > 10_000
    assert json.loads((out / "metrics.json").read_text())["status"] == "ok"
    # The same config again, and another seed, in this process.
    again, other = tmp_path / "again", tmp_path / "other"
    run_montecarlo(_config(), again, progress=False)
    assert (again / "draws.csv").read_text() == (out / "draws.csv").read_text()
    run_montecarlo(_config("seed=1"), other, progress=False)
    assert (other / "draws.csv").read_text() != (out / "draws.csv").read_text()


def test_montecarlo_bad_input_is_one_line(tmp_path):
    for overrides, key in ((["montecarlo.n=0"], "montecarlo.n"),
                           (["montecarlo.theta0.dist=cauchy"], "montecarlo.theta0.dist"),
                           (["montecarlo.M_factor={dist:uniform,a:-1,b:0.5}"], "montecarlo.M_factor"),
                           (["montecarlo.controllers=[asta,pid]"], "montecarlo.controllers"),
                           (["montecarlo.controllers=[asta,sta,asta]"],
                            "montecarlo.controllers: asta is named more than once"),
                           # The draws run no cart: a cart setting would be ignored, so it is refused.
                           (["hal.lag_s=0.01"], "hal.lag_s: the Monte Carlo's draws run"),
                           (["hal.latency_periods=2"], "hal.latency_periods: "),
                           (["hal.sensors=realistic"], "hal.sensors: "),
                           (["hal/fault=sensor_stuck"], "hal.fault: "),
                           (["hal=can"], "hal: ")):
        out = tmp_path / "bad"
        proc = cli_refusal("experiment=montecarlo", "montecarlo.n=50", "duration=4", *overrides,
                           f"hydra.run.dir={out}", cwd=tmp_path)
        assert proc.returncode == 2, (overrides, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and key in lines[0] and "Traceback" not in proc.stderr, proc.stderr
        assert not (out / "draws.csv").exists()
