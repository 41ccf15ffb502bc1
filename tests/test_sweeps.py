"""Beyond one machine: sharded Monte Carlo on any launcher (merged equals
unsharded, draw for draw) and resumable, content-addressed sweeps."""

import csv
import json
import signal
import subprocess
import time
from pathlib import Path

import pytest

from cpsmc.config.typed import to_dict
from cpsmc.config.compose import compose
from cpsmc.io.store import ResultStore, job_identity
from tests.conftest import cli_refusal, module_in_process, shared_run
from tests.test_cli import RUN, run_cli

MC = ["experiment=montecarlo", "montecarlo.n=200", "duration=2"]
MERGED = ("draws.csv", "summary.csv", "summary.md")


@pytest.fixture(scope="module")
def unsharded(tmp_path_factory):
    out = tmp_path_factory.mktemp("mc") / "one"
    proc = run_cli(*MC, f"hydra.run.dir={out}", cwd=out.parent)
    assert proc.returncode == 0, proc.stderr
    return out


# Through submitit every shard is a process of its own: two of them there.
@pytest.mark.parametrize("launcher,spans", [([], [0, 50, 100, 150]),
                                            (["hydra/launcher=submitit_local", "hydra.launcher.timeout_min=5"],
                                             [0, 100])],
                         ids=["basic", "submitit_local"])
def test_sharded_montecarlo_equals_the_unsharded_run(tmp_path, unsharded, launcher, spans):
    sweep = tmp_path / "sweep"
    k = len(spans)
    proc = run_cli("-m", *MC, f"montecarlo.shards={k}", *launcher, f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert f"montecarlo: {k} shards merged" in proc.stdout
    shards = sorted(sweep.glob("*/shard.npz"))
    assert len(shards) == k
    for name in MERGED:
        assert (sweep / name).read_text() == (unsharded / name).read_text(), name
    merged = json.loads((sweep / "metrics.json").read_text())
    assert merged["montecarlo"] == json.loads((unsharded / "metrics.json").read_text())["montecarlo"]
    for png in ("hist.png", "stability_map.png"):
        assert (sweep / png).stat().st_size > 10_000
    # Each shard ran exactly its slice.
    assert sorted(json.loads((p.parent / "metrics.json").read_text())["montecarlo_shard"]["lo"]
                  for p in shards) == spans


def test_the_report_command_merges_shards_and_says_what_is_missing(tmp_path):
    sweep = tmp_path / "sweep"
    proc = run_cli("-m", "experiment=montecarlo", "montecarlo.n=60", "duration=1", "montecarlo.shards=3",
                   f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    full = (sweep / "draws.csv").read_text()
    (sweep / "draws.csv").unlink()
    assert module_in_process("cpsmc.analysis.report", str(sweep), cwd=tmp_path).returncode == 0
    assert (sweep / "draws.csv").read_text() == full
    # A lost shard: the merge covers the others and says so.
    victim = sorted(sweep.glob("*/shard.npz"))[1]
    victim.unlink()
    (victim.parent / "metrics.json").unlink()
    assert module_in_process("cpsmc.analysis.report", str(sweep), cwd=tmp_path).returncode == 0
    assert "Incomplete:** 2 of 3 shards merged" in (sweep / "summary.md").read_text()
    assert json.loads((sweep / "metrics.json").read_text())["incomplete"] is True


def test_rigid_body_montecarlo_runs_through_the_same_shards(tmp_path):
    base = ["experiment=montecarlo", "plant=pymunk", "montecarlo.n=6", "duration=0.5",
            "montecarlo.controllers=[sta,asta]"]
    one = tmp_path / "one"
    proc = run_cli(*base, f"hydra.run.dir={one}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    proc = run_cli("-m", *base, "montecarlo.shards=3", f"hydra.sweep.dir={tmp_path / 'sweep'}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    for name in MERGED:
        assert (tmp_path / "sweep" / name).read_text() == (one / name).read_text(), name
    rows = list(csv.DictReader(open(one / "draws.csv")))
    assert len(rows) == 12 and all(r["ise"] for r in rows if r["status"] == "ok")


@pytest.mark.parametrize("overrides,key", [
    (["montecarlo.shards=4"], "montecarlo.shards: 4 shards run as 4 jobs: add -m"),
    (["montecarlo.shards=4", "montecarlo.shard=4"], "montecarlo.shard: must be 0..3"),
    (["montecarlo.shards=0"], "montecarlo.shards: must be an integer 1..montecarlo.n"),
])
def test_bad_shard_settings_are_one_line(tmp_path, overrides, key):
    proc = cli_refusal("experiment=montecarlo", "montecarlo.n=50", *overrides, cwd=tmp_path)
    assert proc.returncode == 2 and key in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


# --- resumable, content-addressed sweeps ----------------------------------------------------
TABLE1 = ["-m", "experiment=table1"]


def jobs_reused(sweep: Path) -> dict[str, bool]:
    return {p.parent.name: bool(json.loads(p.read_text()).get("reused_from"))
            for p in sweep.glob("*/metrics.json")}


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    return (shared_run(tmp_path_factory, *TABLE1) / "table.csv").read_text()


def test_an_interrupted_sweep_resumes_to_the_same_table(tmp_path, uninterrupted):
    first = tmp_path / "first"
    proc = subprocess.Popen([*RUN, *TABLE1, f"hydra.sweep.dir={first}"], cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(first.glob("*/metrics.json"))) < 3:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) != 0
    done = [p for p in first.glob("*/metrics.json") if json.loads(p.read_text())["status"] == "ok"]
    assert 3 <= len(done) < 9, "the sweep was stopped mid-way"
    second = tmp_path / "second"
    proc = run_cli(*TABLE1, "sweep.reuse=true", f"hydra.sweep.dir={second}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (second / "table.csv").read_text() == uninterrupted
    reused = jobs_reused(second)
    assert sum(reused.values()) == len(done), reused  # what finished was reused, the rest ran
    assert "reused from the results store" in (second / "table.md").read_text()
    # Everything is in the store now: a third run computes nothing.
    third = tmp_path / "third"
    proc = run_cli(*TABLE1, "sweep.reuse=true", f"hydra.sweep.dir={third}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert all(jobs_reused(third).values()) and len(jobs_reused(third)) == 9
    assert proc.stdout.count("(reused)") == 9
    assert (third / "table.csv").read_text() == uninterrupted
    logs = sorted(third.glob("*/run.mcap"))
    assert len(logs) == 9 and all(p.stat().st_size > 1000 for p in logs)  # the logs came along
    # The figures of the same results: copied from the store, byte for byte.
    for scenario in ("nominal", "uncertainty", "disturbance"):
        assert (third / f"fig_{scenario}.png").read_bytes() == (second / f"fig_{scenario}.png").read_bytes()
    assert len(list((tmp_path / ".cpsmc" / "store" / "figures").rglob("*.png"))) == 3


def test_a_figure_of_the_same_results_is_copied_not_drawn(tmp_path, monkeypatch):
    from cpsmc.analysis import report
    sweep = tmp_path / "sweep"
    proc = run_cli("-m", "controller=fosmc,sta", "duration=0.5", f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    drawn = (sweep / "fig_nominal.png").read_bytes()
    (sweep / "fig_nominal.png").unlink()

    def no_drawing(*args, **kwargs):
        raise AssertionError("drawn, not copied")

    monkeypatch.setattr(report, "draw_figure", no_drawing)
    report.write_figures(sweep, report.collect(sweep))
    assert (sweep / "fig_nominal.png").read_bytes() == drawn
    # Other results (one job's metrics changed): another figure, drawn.
    metrics = next(sweep.glob("0_*/metrics.json"))
    data = json.loads(metrics.read_text())
    metrics.write_text(json.dumps({**data, "ise": data["ise"] * 2}))
    with pytest.raises(AssertionError, match="drawn, not copied"):
        report.write_figures(sweep, report.collect(sweep))
    # The store's place read from an edited hydra.yaml: the report files into no store it would make.
    monkeypatch.undo()
    made = tmp_path / "made" / "up"
    for hydra_yaml in sweep.glob("*/.hydra/hydra.yaml"):
        hydra_yaml.write_text(hydra_yaml.read_text().replace(f"cwd: {tmp_path}\n", f"cwd: {made}\n"))
    report.write_figures(sweep, report.collect(sweep))
    assert (sweep / "fig_nominal.png").exists() and not (tmp_path / "made").exists()


def test_a_figure_of_a_sweep_that_did_not_run_whole_is_drawn_but_never_filed(tmp_path):
    from cpsmc.analysis import report
    sweep = tmp_path / "sweep"
    proc = run_cli("-m", "controller=fosmc,sta", "duration=0.5", f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    kept = tmp_path / ".cpsmc" / "store" / "figures"
    before = sorted(kept.rglob("*.png"))
    assert len(before) == 1  # the whole sweep's one figure
    metrics = next(sweep.glob("0_*/metrics.json"))  # one job as a stopped sweep leaves it
    metrics.write_text(json.dumps({**json.loads(metrics.read_text()), "status": "aborted",
                                   "abort_reason": "stopped by SIGTERM"}))
    (sweep / "fig_nominal.png").unlink()
    summary = report.report(sweep)
    assert summary["incomplete"] and (sweep / "fig_nominal.png").exists()  # drawn, for this report
    assert sorted(kept.rglob("*.png")) == before  # and not filed


def test_a_changed_value_reruns_exactly_the_jobs_it_affects(tmp_path):
    base = ["-m", "controller=sta,asta", "duration=1", "sweep.reuse=true"]
    proc = run_cli(*base, "controller.Ts=1e-4,2e-4", f"hydra.sweep.dir={tmp_path / 'a'}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert not any(jobs_reused(tmp_path / "a").values())
    proc = run_cli(*base, "controller.Ts=1e-4,5e-4", f"hydra.sweep.dir={tmp_path / 'b'}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    reused = {name: r for name, r in jobs_reused(tmp_path / "b").items()}
    assert reused == {n: "Ts=0.0001" in n for n in reused}, reused
    # A store elsewhere (a shared cluster path, say): nothing in it yet.
    proc = run_cli(*base, "controller.Ts=1e-4", f"sweep.store={tmp_path / 'shared'}",
                   f"hydra.sweep.dir={tmp_path / 'c'}", cwd=tmp_path)
    assert proc.returncode == 0 and not any(jobs_reused(tmp_path / "c").values())
    assert list((tmp_path / "shared").glob("*/*/metrics.json"))


def test_identity_is_the_config_that_computes(tmp_path):
    a = to_dict(compose(["controller=asta"]))
    assert job_identity(a) == job_identity(to_dict(compose(["controller=asta", "live=true", "sweep.reuse=true"])))
    assert job_identity(a) != job_identity(to_dict(compose(["controller=asta", "duration=5"])))
    assert job_identity(a) != job_identity(to_dict(compose(["controller=asta", "controller.alpha_m=3"])))


def test_unfinished_jobs_are_never_filed_or_reused(tmp_path):
    store = ResultStore(tmp_path / "store")
    job = tmp_path / "job"
    job.mkdir()
    cfg = to_dict(compose([]))
    for status in ("aborted", "error"):
        (job / "metrics.json").write_text(json.dumps({"status": status}))
        assert store.file("ab" * 32, job, cfg) is None
    assert store.lookup("ab" * 32) is None
    (job / "metrics.json").write_text(json.dumps({"status": "fell", "ise": 1.0}))
    entry = store.file("ab" * 32, job, cfg)
    assert store.lookup("ab" * 32) == entry  # a fall is a result


class CountingLoader:
    """A config loader that counts whole compositions (load_sweep_config) and
    hands everything to Hydra's."""

    def __init__(self, loader):
        self.loader, self.composed = loader, []

    def load_sweep_config(self, master, overrides):
        self.composed.append(list(overrides))
        return self.loader.load_sweep_config(master, overrides)

    def list_groups(self, parent):
        return self.loader.list_groups(parent)


def test_a_job_composed_from_its_groups_composition_is_hydras_composition():
    """cpsmc's sweeper composes the config groups that jobs share once
    (cpsmc.config.hydra_private.SweepJobs): each job's config, hydra
    node included (its override lists and directory name), and each error,
    is what Hydra's load_sweep_config gives for that job."""
    from omegaconf import OmegaConf

    from cpsmc.config.hydra_private import Composer, SweepJobs

    composer = Composer({})
    try:
        master = composer.compose(["hydra.sweep.dir=/tmp/cpsmc-never-written", "hydra.mode=MULTIRUN"], multirun=True)
        hydra_loader = composer.hydra.config_loader
        loader = CountingLoader(hydra_loader)
        # (job, whether it shares a composition of its groups with a job before it)
        cases = [
            (["controller=sta", "scenario=nominal", "duration=0.5"], False),
            (["controller=sta", "scenario=nominal", "duration=1.0"], True),
            (["controller.Ts=0.002", "controller=sta", "scenario=nominal", "seed=3"], True),  # a value before a group
            (["controller=sta", "x0=[0.2,0,0,0]", "scenario=nominal"], True),
            (["scenario=nominal", "controller=sta", "seed=1"], False),  # the same groups in another order
            (["controller=asta", "hal/fault=drop_5pct", "plant.m=2"], False),
            (["controller=asta", "hal/fault=drop_5pct", "plant.m=3", "~seed"], True),
            (["experiment=table1", "controller=fosmc", "duration=2"], False),
            (["controller={Ts: 0.002}", "scenario=nominal"], False),  # a mapping for a group: a value
            (["controller=sta", "scenario=nominal", "hydra.job.chdir=true"], False),  # a hydra.* key: composed whole
            (["controller=sta", "scenario=nominal", "plant.nosuch=1"], False),  # errors: Hydra's own
            (["controller=sta", "scenario=nominal", "duration=fast"], False),
            (["controller=nosuch", "duration=1"], False),
            (["controller=asta", "+hal/fault=drop_5pct"], False),
            (["controller=sta", "scenario=nominal", "seed=1,2"], False),  # a sweep in a job: Hydra refuses it
            (["controller=sta", "scenario=nominal", "hydra={verbose: true}"], False),  # the hydra node: whole
        ]
        jobs = SweepJobs(loader, master, [job for job, _ in cases])
        for job, shares in cases:
            before = len(loader.composed)
            try:
                expected = hydra_loader.load_sweep_config(master, list(job))
            except Exception as exc:
                with pytest.raises(type(exc)) as raised:
                    jobs.compose(job)
                assert str(raised.value) == str(exc), job
                continue
            got = jobs.compose(job)
            assert (len(loader.composed) == before) == shares, (job, loader.composed[before:])
            assert OmegaConf.to_yaml(got) == OmegaConf.to_yaml(expected), job
            assert got.hydra.job.override_dirname == expected.hydra.job.override_dirname != ""
            assert OmegaConf.is_struct(got) and not OmegaConf.is_readonly(got.hydra)
            task = [key for key in expected if key != "hydra"]  # (hydra.* resolves only in a job)
            assert OmegaConf.to_container(OmegaConf.masked_copy(got, task), resolve=True) == \
                OmegaConf.to_container(OmegaConf.masked_copy(expected, task), resolve=True)
        assert loader.composed[0] == ["controller=sta", "scenario=nominal"]  # shared: the groups alone
        assert ["experiment=table1", "controller=fosmc", "duration=2"] in loader.composed  # alone: the job
    finally:
        composer.close()


def test_a_second_sweep_into_one_directory_is_said_to_mix_the_two(tmp_path):
    sweep = tmp_path / "sweep"
    first = run_cli("-m", "controller=fosmc,sta", "duration=0.2", f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    assert "Mixed sweeps" not in (sweep / "table.md").read_text()
    again = run_cli("-m", "controller=fosmc,sta", "duration=0.2", f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert again.returncode == 0 and "more than one sweep" not in again.stderr  # the same sweep, re-run
    own = tmp_path / "own"  # one sweep, its directories named by the user: no job number in them
    named = run_cli("-m", "controller=fosmc,sta", "duration=0.2", f"hydra.sweep.dir={own}",
                    "hydra.sweep.subdir=${seed}_${controller.name}", cwd=tmp_path)
    assert named.returncode == 0 and "more than one sweep" not in named.stderr, named.stderr
    other = run_cli("-m", "controller=asta", "duration=0.5", f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert other.returncode == 0, other.stderr
    assert "holds the jobs of more than one sweep command (job 0: 0_controller=asta,duration=0.5" in other.stderr
    assert "**Mixed sweeps:**" in (sweep / "table.md").read_text()
