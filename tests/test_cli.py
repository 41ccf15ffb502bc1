"""The command line as a user runs it: experiments/run.py in a subprocess."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from tests.conftest import cli_in_process, cli_refusal, module_in_process

ROOT = Path(__file__).resolve().parent.parent
RUN = [sys.executable, str(ROOT / "experiments" / "run.py")]


def run_cli(*args, cwd, timeout=300, own_process=False):
    """``python experiments/run.py ARGS`` in ``cwd``: in this process (its
    very entry, Hydra included: tests/conftest.py cli_in_process), or with
    ``own_process`` as a subprocess, where the process itself is what a test
    looks at. Returns an object like subprocess.run's."""
    # A launcher that runs the jobs in other processes (joblib, submitit) unpickles
    # their configs there, where classes this test process registered do not exist.
    other = any(a.startswith("hydra/launcher=") and a.split("=", 1)[1] not in ("basic", "cpsmc") for a in args)
    if not (own_process or other):
        return cli_in_process(*args, cwd=cwd)
    return subprocess.run([*RUN, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def sweep_table(tmp, *args) -> str:
    """Run the sweep ``args`` into ``tmp/sweep``; its table.csv."""
    proc = run_cli(*args, f"hydra.sweep.dir={tmp / 'sweep'}", cwd=tmp)
    assert proc.returncode == 0, proc.stderr
    return (tmp / "sweep" / "table.csv").read_text()


@pytest.fixture(scope="module")
def single_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("single") / "run"
    proc = run_cli("controller=asta", "scenario=disturbance", "duration=4", f"hydra.run.dir={out}",
                   cwd=out.parent)
    assert proc.returncode == 0, proc.stderr
    return out, proc


def test_single_run_writes_log_and_metrics(single_run):
    out, proc = single_run
    assert (out / "run.mcap").is_file() and (out / "metrics.json").is_file()
    assert (out / ".hydra" / "config.yaml").is_file()
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("status", "controller", "scenario", "plant", "model", "ise", "iae", "energy",
                "energy_normalized", "settling_time_s", "fell_at_s"):
        assert key in metrics
    assert metrics["status"] == "ok" and metrics["controller"] == "asta"
    assert "asta/disturbance" in proc.stdout and "ISE" in proc.stdout


def test_mcap_reads_back_with_schemas_and_ordered_times(single_run):
    out, _ = single_run
    with open(out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {}
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            schemas[channel.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
        last = {}
        counts = {}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            schemas[channel.id].validate(json.loads(message.data))
            assert message.log_time >= last.get(channel.topic, 0), channel.topic
            last[channel.topic] = message.log_time
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        assert counts["/cartpole/state"] >= 4000  # 1 kHz for 4 s
        assert counts["/controller/control"] == counts["/cartpole/state"]
        assert counts["/run/metrics"] == 1
        assert counts["/scenario/events"] >= 3  # pulse start, end, run end
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert "disturbance" in metadata["cpsmc"]["config"]
        assert "amplitude_N: 5.0" in metadata["cpsmc"]["config"]
        assert json.loads(metadata["cpsmc"]["overrides"])[:2] == ["controller=asta", "scenario=disturbance"]
        assert metadata["cpsmc"]["seed"] == "0"
        attachments = [a.name for a in reader.iter_attachments()]
        assert attachments == ["config.yaml"]
    # log time = simulated time: the last state message is at the run's end
    assert last["/cartpole/state"] == pytest.approx(4e9, abs=1e6)


BAD_INPUTS = [
    (["controller=nope"], "controller: no option 'nope'"),
    (["plant.nope=1"], "plant.nope: unknown key"),
    (["+plant.nope=1"], "plant.nope: unknown key"),
    (["plant.m=heavy"], "plant.m:"),
    (["plant.m=-0.25"], "plant.m: must be"),
    (["plant.M=0"], "plant.M: must be"),
    (["plant.l=0"], "plant.l: must be"),
    (["controller.Ts=0"], "controller.Ts: must be"),
    (["plant.dt=-1e-4"], "plant.dt: must be"),
    (["controller.Ts=1.5e-4"], "controller.Ts: must be a whole multiple of plant.dt"),
    (["duration=0"], "duration: must be"),
    (["plant.model=upright", "controller.surface=as_printed"], "controller.c: surface"),
    (["controller.c=[1,2]"], "controller.c: need three"),
    (["hal=can", "hal.busy_wait=true", "hal.virtual_cart_process=false"],
     "hal.busy_wait: must be false with the cart in the controller's thread"),
    (["hal=can", "hal.busy_wait=maybe"], "hal.busy_wait:"),
    (["plant.m=0,0"], "plant.m: 0,0 is a sweep: add -m"),  # found by the hypothesis test below
    (["live=true", "live.port=-1"], "live.port: must be a port number"),
    (["sweep.reuse=maybe"], "sweep.reuse:"),
    (["scenario.events=[{kind: bogus}]"], "scenario.events[0].kind: no plant event 'bogus'"),
    (["objective.fall_penalty=-1"], "objective.fall_penalty: must be a finite number >= 0"),
    (["~controller"], "controller: no option chosen for this config group (a ~controller override removes it"),
    (["~scenario"], "scenario: no option chosen for this config group (a ~scenario override removes it"),
]


@pytest.mark.parametrize("overrides,expected", BAD_INPUTS, ids=[" ".join(o) for o, _ in BAD_INPUTS])
def test_bad_input_is_one_line_nonzero_and_writes_nothing(tmp_path, overrides, expected):
    out = tmp_path / "run"
    proc = cli_refusal(*overrides, f"hydra.run.dir={out}", cwd=tmp_path)
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ") and expected in lines[0], lines[0]
    assert "Traceback" not in proc.stderr + proc.stdout
    assert not (out / "run.mcap").exists() and not (out / "metrics.json").exists()


def test_a_typo_in_a_defaults_list_interpolation_is_named_as_one(tmp_path):
    (tmp_path / "mine" / "experiment").mkdir(parents=True)
    (tmp_path / "mine" / "experiment" / "typo.yaml").write_text(
        "# @package _global_\ndefaults:\n  - override /scenario: ${contrler}\n")
    proc = cli_refusal("--config-dir", str(tmp_path / "mine"), "experiment=typo", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "error: defaults list: 'contrler' is no config group to interpolate (${contrler})"


def test_bad_sweep_value_is_refused_before_any_job(tmp_path):
    sweep = tmp_path / "sweep"
    proc = cli_in_process("-m", "controller=fosmc,nope", f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert proc.returncode == 2
    assert "controller: no option 'nope'" in proc.stderr
    assert not sweep.exists()


@pytest.fixture(scope="module")
def nine_job_sweep(tmp_path_factory):
    sweep = tmp_path_factory.mktemp("sweep") / "s"
    proc = run_cli("-m", "controller=fosmc,sta,asta", "scenario=nominal,uncertainty,disturbance",
                   "duration=4", f"hydra.sweep.dir={sweep}", cwd=sweep.parent, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return sweep


def test_nine_job_multirun_writes_table_and_figures(nine_job_sweep):
    sweep = nine_job_sweep
    rows = list(csv.DictReader(open(sweep / "table.csv")))
    assert len(rows) == 9
    assert {(r["controller"], r["scenario"]) for r in rows} == {
        (c, s) for c in ("fosmc", "sta", "asta") for s in ("nominal", "uncertainty", "disturbance")}
    assert all(r["status"] == "ok" for r in rows)
    assert all(float(r["ise_paper"]) > 0 and float(r["ise_ratio"]) > 0 for r in rows)
    md = (sweep / "table.md").read_text()
    assert md.count("\n| ") == 10  # header + 9 rows
    assert "normalised" in md
    for scenario in ("nominal", "uncertainty", "disturbance"):
        png = sweep / f"fig_{scenario}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    claims = (sweep / "claims.md").read_text()
    assert "FOSMC delivers the least energy" in claims


def test_a_report_s_figures_drawn_on_one_figure_are_those_of_a_new_figure_each(nine_job_sweep, tmp_path, monkeypatch):
    from cpsmc.analysis import report

    jobs = report.collect(nine_job_sweep)
    tasks = [task for task, _ in report.figure_tasks(nine_job_sweep, jobs, report.PANELS, "Figs. 3-9")]
    # The sweep drew its second and third figure on the axes of its first.
    for task in tasks[1:]:
        fresh = tmp_path / f"fresh_{task['scenario']}.png"
        assert report.draw_figure(**{**task, "path": str(fresh)})
        assert fresh.read_bytes() == Path(task["path"]).read_bytes(), task["scenario"]
    # After whole groups: one with a log missing, one without ASTA's (its α panel has no
    # line), then one with none (no line sets the limits).
    partial = {**tasks[0], "members": [dict(m) for m in tasks[0]["members"]]}
    partial["members"][1]["job_dir"] = str(tmp_path / "gone")
    no_asta = {**tasks[1], "members": [dict(m) for m in tasks[1]["members"]]}
    no_asta["members"][-1]["job_dir"] = str(tmp_path / "gone")
    assert no_asta["members"][-1]["controller"] == "asta"
    empty = {**tasks[1], "members": [dict(m, job_dir=str(tmp_path / "gone")) for m in tasks[1]["members"]]}
    figure = report.PanelFigure(report.PANELS)
    assert report.draw_figure(**{**tasks[2], "path": str(tmp_path / "first.png")}, figure=figure)
    for name, task in (("partial", partial), ("no_asta", no_asta), ("empty", empty)):
        reused, fresh = tmp_path / f"{name}_reused.png", tmp_path / f"{name}_fresh.png"
        assert not report.draw_figure(**{**task, "path": str(reused)}, figure=figure)
        assert not report.draw_figure(**{**task, "path": str(fresh)})
        assert reused.read_bytes() == fresh.read_bytes(), name
    # Logs that are read but hold none of the panels' series: no line, so no limits either.
    real = report.load_trajectory
    monkeypatch.setattr(report, "load_trajectory", lambda job_dir, points=None: (
        {"other.t": np.arange(3.0), "other.x": np.ones(3)} if Path(job_dir).name == "odd" else real(job_dir, points)))
    odd = {**tasks[0], "members": [dict(m, job_dir=str(tmp_path / "odd")) for m in tasks[0]["members"]]}
    assert report.draw_figure(**{**tasks[2], "path": str(tmp_path / "again.png")}, figure=figure)
    assert report.draw_figure(**{**odd, "path": str(tmp_path / "odd_reused.png")}, figure=figure)
    assert report.draw_figure(**{**odd, "path": str(tmp_path / "odd_fresh.png")})
    assert (tmp_path / "odd_reused.png").read_bytes() == (tmp_path / "odd_fresh.png").read_bytes()


def test_report_rebuilds_from_files(nine_job_sweep, tmp_path):
    before = (nine_job_sweep / "table.csv").read_text()
    (nine_job_sweep / "table.csv").unlink()
    (nine_job_sweep / "fig_nominal.png").unlink()
    proc = module_in_process("cpsmc.analysis.report", str(nine_job_sweep), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (nine_job_sweep / "table.csv").read_text() == before
    assert (nine_job_sweep / "fig_nominal.png").exists()
    missing = module_in_process("cpsmc.analysis.report", str(tmp_path / "nothing"), cwd=tmp_path)
    assert missing.returncode == 2 and "not found" in missing.stderr
    readme = module_in_process("cpsmc.analysis.report", "--readme", str(nine_job_sweep), cwd=tmp_path)
    assert readme.returncode == 0 and readme.stdout.count("\n| ") + readme.stdout.startswith("| ") >= 9


def test_a_fallen_job_is_a_row_not_a_crashed_sweep(tmp_path):
    sweep = tmp_path / "s"
    proc = run_cli("-m", "plant.model=upright", "controller=fosmc", "controller.surface=preset,as_printed",
                   "controller.allow_unstable_surface=true", "duration=2", f"hydra.sweep.dir={sweep}",
                   cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = {r["surface"]: r for r in csv.DictReader(open(sweep / "table.csv"))}
    assert rows["preset"]["status"] == "ok"
    assert rows["as_printed"]["status"] == "fell"
    assert float(rows["as_printed"]["fell_at_s"]) < 1.0


def test_a_single_run_is_composed_once_and_writes_what_plain_hydra_writes(tmp_path, monkeypatch):
    """The command line starts a single run from the composition it checked
    (cpsmc.config.hydra_private.Composer.run): Hydra composes nothing more,
    and the run directory holds what a plain ``@hydra.main`` of the same task
    writes for the same command line: .hydra/config.yaml, overrides.yaml and
    hydra.yaml (but for the directory's own name), the same metrics."""
    import hydra
    from hydra._internal.config_loader_impl import ConfigLoaderImpl

    from cpsmc.app.runner import run_job
    from cpsmc.config.compose import CONF_DIR
    from tests.conftest import _captured

    calls = []
    original = ConfigLoaderImpl.load_configuration
    monkeypatch.setattr(ConfigLoaderImpl, "load_configuration",  # the test counts; the code patches nothing
                        lambda self, *a, **k: calls.append(1) or original(self, *a, **k))
    args = ["controller=sta", "scenario=disturbance", "duration=0.3", "+hydra.job.env_set.CPSMC_X=1"]
    proc = cli_in_process(*args, f"hydra.run.dir={tmp_path / 'cpsmc'}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert len(calls) == 1  # the preflight's; @hydra.main would compose twice more

    @hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
    def plain(cfg):
        return run_job(cfg)

    proc = _captured(tmp_path, ["run.py", *args, f"hydra.run.dir={tmp_path / 'plain'}"], plain)
    assert proc.returncode == 0, proc.stderr
    for name in ("config.yaml", "overrides.yaml", "hydra.yaml"):
        ours = (tmp_path / "cpsmc" / ".hydra" / name).read_text()
        assert ours.replace(str(tmp_path / "cpsmc"), str(tmp_path / "plain")) == \
            (tmp_path / "plain" / ".hydra" / name).read_text(), name
    metrics = [json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("cpsmc", "plain")]
    assert metrics[0]["status"] == "ok" and metrics[0]["ise"] == metrics[1]["ise"]


def test_a_failing_single_run_is_reported_as_hydra_reports_it(tmp_path, monkeypatch):
    """An exception in the job (after the preflight let the config through)
    ends the command as under @hydra.main: Hydra's message, exit code 1."""
    import cpsmc.app.runner as runner

    def broken(cfg):
        raise RuntimeError("the job broke")

    monkeypatch.setattr(runner, "run_job", broken)  # the test breaks the job; the code patches nothing
    proc = cli_in_process("duration=0.2", f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    assert proc.returncode == 1 and "the job broke" in proc.stderr, proc.stderr


def test_an_unknown_flag_is_refused_by_hydras_parser(tmp_path):
    proc = cli_in_process("--no-such-flag", "duration=0.2", cwd=tmp_path)
    assert proc.returncode == 2 and "unrecognized arguments: --no-such-flag" in proc.stderr, proc.stderr
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("args", [["--multi", "duration=0.2"], ["--config-na=config", "duration=0.2"],
                                  ["--run", "-m", "duration=0.2"]])
def test_a_flag_hydra_reads_otherwise_is_refused_in_one_line(tmp_path, args):
    """An abbreviation Hydra's parser expands (``--multi``: a sweep to Hydra)
    would run what cpsmc did not check: refused, nothing written."""
    proc = cli_in_process(*args, f"hydra.run.dir={tmp_path / 'run'}", f"hydra.sweep.dir={tmp_path / 'sweep'}",
                          cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: "), proc.stderr
    assert not any(tmp_path.iterdir())


def test_a_relative_config_path_is_where_hydra_main_looks(tmp_path):
    """``--config-path`` relative: the preflight composes from the directory
    @hydra.main would search (relative to the module of its task function)."""
    from hydra._internal.utils import create_automatic_config_search_path

    from cpsmc.config.hydra_private import TASK_MODULE, Composer

    composer = Composer({"config_path": "../conf"})
    try:
        ours = [(e.provider, e.path) for e in composer.hydra.config_loader.config_search_path.get_path()]
    finally:
        composer.close()
    theirs = [(e.provider, e.path) for e in create_automatic_config_search_path(None, TASK_MODULE, "../conf").get_path()]
    assert ("main", "pkg://cpsmc/conf") in theirs and ours == theirs


def test_hydra_verbose_shows_hydra_s_debug_information(tmp_path):
    proc = cli_in_process("hydra.verbose=hydra", "duration=0.2", f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert all(what in proc.stdout for what in ("Installed Hydra Plugins", "Config search path", "Defaults List"))
