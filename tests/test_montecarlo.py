"""experiment=montecarlo as a user runs it: every output, seeded, one-line errors."""

import csv
import json

from cpsmc.app.prepare import prepare
from cpsmc.config.compose import compose
from cpsmc.studies.montecarlo import run_montecarlo
from tests.conftest import cli_in_process, cli_refusal
from tests.test_cli import run_cli


def _run(tmp_path, *overrides, name="mc"):
    out = tmp_path / name
    proc = run_cli("experiment=montecarlo", "montecarlo.n=50", "duration=4", *overrides,
                   f"hydra.run.dir={out}", cwd=tmp_path)
    return out, proc


def _config(*overrides):
    """The built experiment of a small Monte Carlo (its controllers from cpsmc's own conf/)."""
    return prepare(compose(["experiment=montecarlo", "montecarlo.n=50", "duration=4", *overrides]))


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


def test_a_montecarlo_key_without_a_montecarlo_is_named_in_one_line(tmp_path):
    """``montecarlo.n=5`` without experiment=montecarlo: the key, what is
    missing and what sets it, from the command line (a run and a sweep's job)
    and the Python API; nothing is written."""
    import pytest

    import cpsmc
    from cpsmc.common.errors import ConfigError

    said = "montecarlo.n: montecarlo is null in this config, so it has no n (experiment=montecarlo sets it)"
    for proc in (cli_refusal("montecarlo.n=5", "duration=1", cwd=tmp_path),
                 cli_in_process("-m", "montecarlo.n=5,6", "duration=1", cwd=tmp_path)):
        assert proc.returncode == 2 and proc.stderr.strip().splitlines()[0].startswith(f"error: {said}"), proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    with pytest.raises(ConfigError, match="montecarlo.theta0.dist: montecarlo is null in this config"):
        cpsmc.compose(["plant.dt=0.001", "montecarlo.theta0.dist=normal"])
    with pytest.raises(ConfigError, match=said.replace("(", r"\(").replace(")", r"\)")):
        cpsmc.compose(["+montecarlo.n=5"])  # (appending below a null node is the same mistake)
    assert not any(tmp_path.iterdir())


def test_each_controller_is_composed_as_its_own_run_composes_it(tmp_path):
    """A controller's gains in the user's --config-dir are that controller's
    in a Monte Carlo whichever controller the run itself is (its row is the
    same as when it is the run's own controller: the gains file sets none of
    the keys every controller takes from the run's own, such as Ts), and they
    are part of the job's identity: after an edit of them the results store
    answers nothing."""
    user = tmp_path / "user"
    (user / "gains").mkdir(parents=True)
    (user / "gains" / "sta_ode.yaml").write_text("lam: 3.0\nW: 3.0\n")
    base = ["--config-dir", str(user), "experiment=montecarlo", "montecarlo.n=8", "duration=1",
            "montecarlo.disturbance_start_s=0.5", "montecarlo.controllers=[asta,sta]", "sweep.reuse=true"]

    def sta_row(name, *more):
        proc = cli_in_process(*base, *more, f"hydra.run.dir={tmp_path / name}", cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        rows = {r["controller"]: r for r in csv.DictReader(open(tmp_path / name / "summary.csv"))}
        return rows["sta"], "montecarlo: reused" in proc.stdout

    other, reused = sta_row("other")
    assert not reused
    assert sta_row("own", "controller=sta") == (other, False)
    assert sta_row("again") == (other, True)  # (the store answers an unchanged job)
    (user / "gains" / "sta_ode.yaml").write_text("lam: 2.0\nW: 3.0\n")
    edited, reused = sta_row("edited")
    assert not reused and edited["ise_p50"] != other["ise_p50"]


def test_a_monte_carlo_run_composes_each_other_controller_once(tmp_path):
    """The run composes the controllers other than its own as its preflight
    did, from the same files: the process's composition memo answers them
    (cpsmc.config.compose.MEMO, keyed by everything a composition reads)."""
    from cpsmc.config.compose import MEMO

    MEMO.clear()
    hits = MEMO.hits
    proc = cli_in_process("experiment=montecarlo", "montecarlo.n=4", "duration=0.5",
                          "montecarlo.controllers=[fosmc,sta,asta]", f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert MEMO.hits - hits == 2  # fosmc and sta: composed by the preflight, remembered for the run
