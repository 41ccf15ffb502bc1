"""Benchmark: sweeps beyond one process.

1. ``-m experiment=table1`` end to end (the command, from its start to the
   report written), from an empty results store and no state kept between
   commands but the compiled-kernel cache (warmed once first, as on any
   machine after its first run: compiling is not start-up), against **Hydra's floor** measured in the same run: a bare
   ``@hydra.main`` app over cpsmc's own ``conf/`` (schemas registered, the
   task does nothing, no report callback) swept over the same nine jobs with
   Hydra's basic sweeper and launcher; then the same sweep re-run with
   ``sweep.reuse=true`` against a store that holds every job (nothing is
   simulated; every entry verified by SHA-256). The three alternate, round by
   round; best of ``--repeat`` each. Targets: table1 <= 1.5x the floor, the
   fully reused re-run <= 1.0x. Also: the reuse verification cost per job
   (hashing an entry's files, three times for a reused job) beside the time to run it.
2. A single run's start-up: ``experiments/run.py duration=1`` (the command
   line composes the config once, checks it and runs from that composition)
   against, in the same run and alternated, the same task behind the same
   preflight handed to ``@hydra.main`` (which composes twice more: to read
   ``hydra.mode``, then to run), and plain ``@hydra.main`` of the task with no
   preflight at all. Best of ``--repeat`` (at least 5) each.
3. Monte Carlo, ``--draws`` (default 100,000) draws x 10 s at dt = 1 ms for
   one controller (ASTA): one shard (one process) against 4 shards on
   ``hydra/launcher=local_parallel`` (joblib, every core), in the same run;
   lane-steps per second of each, wall clock of the whole command.

    python benchmarks/bench_sweeps.py [--repeat 3] [--draws 100000] [--only startup|single|montecarlo]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: How often a reused job's files are hashed: cpsmc.app.cli.check_job's lookup, the runner's
#: lookup, and ResultStore.restore's check of the copies it made.
VERIFICATIONS_PER_REUSE = 3
RUN = [sys.executable, str(ROOT / "experiments" / "run.py")]


def timed(args: list[str], cwd: Path, env: dict | None = None) -> float:
    t0 = time.perf_counter()
    subprocess.run([*RUN, *args], cwd=cwd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   env=None if env is None else {**os.environ, **env})
    return time.perf_counter() - t0


#: Hydra's floor: its own start-up, composition and job loop over cpsmc's configs, nothing else.
FLOOR_APP = """
import hydra
from cpsmc.config.compose import CONF_DIR, register

register()


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
def nothing(cfg):
    return None


nothing()
"""


def startup(repeat: int) -> None:
    import shutil

    from cpsmc.io.store import ResultStore

    work = Path(tempfile.mkdtemp(prefix="bench-sweeps-"))
    store = work / "store"
    floor_app = work / "floor.py"
    floor_app.write_text(FLOOR_APP)
    table1 = ["-m", "experiment=table1", f"sweep.store={store}"]

    def first(name: str) -> float:
        shutil.rmtree(store, ignore_errors=True)
        return timed([*table1, f"hydra.sweep.dir={work / name}"], work)

    def floor(name: str) -> float:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, str(floor_app), "-m", "experiment=table1", "~hydra.callbacks.sweep_report",
                        f"hydra.sweep.dir={work / name}"], cwd=work, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return time.perf_counter() - t0

    first("warm-up")  # compiled kernels on disk, as on any machine after its first run
    floor("floor-warm-up")
    first("filled")  # the store the re-runs reuse
    fresh, floors, reused = [], [], []
    for i in range(repeat):
        floors.append(floor(f"floor{i}"))
        reused.append(timed([*table1, "sweep.reuse=true", f"hydra.sweep.dir={work / f'reused{i}'}"], work))
        fresh.append(first(f"fresh{i}"))
        if i < repeat - 1:
            first("filled")
        else:
            shutil.copytree(work / "fresh0", work / "kept", dirs_exist_ok=True)
    jobs = [json.loads(p.read_text()) for p in (work / "reused0").glob("*/metrics.json")]
    assert len(jobs) == 9 and all(j.get("reused_from") for j in jobs), "the re-run simulated something"
    same = all((work / "fresh0" / "table.csv").read_text() == (work / d / "table.csv").read_text()
               for d in ("reused0", f"fresh{repeat - 1}"))
    # Verification cost: hashing one entry's files, against running that job.
    entries = sorted(p.parent for p in store.rglob("identity.json"))
    t0 = time.perf_counter()
    for entry in entries:
        ResultStore(store).verify(entry.name)
    verify = (time.perf_counter() - t0) / max(1, len(entries))
    run_s = [json.loads(p.read_text())["wall_time_s"] for p in (work / "fresh0").glob("*/metrics.json")]

    def runs(values):
        return f"best {min(values):.2f} s of {', '.join(f'{t:.2f}' for t in values)}"

    best_floor = min(floors)
    print(f"Hydra's floor (nine jobs that do nothing): {runs(floors)}")
    print(f"-m experiment=table1, end to end:          {runs(fresh)}  ({min(fresh) / best_floor:.2f}x the floor; "
          f"target <= 1.5x: {'met' if min(fresh) <= 1.5 * best_floor else 'NOT met'})")
    print(f"  re-run, every job reused:                {runs(reused)}  ({min(reused) / best_floor:.2f}x the floor; "
          f"target <= 1.0x: {'met' if min(reused) <= best_floor else 'NOT met'})")
    print(f"  reuse verification: {1e3 * verify:.1f} ms to hash one entry's files; a reused job is verified "
          f"{VERIFICATIONS_PER_REUSE} times (the sweeper's check, the runner's lookup, the restored copies): "
          f"{1e3 * VERIFICATIONS_PER_REUSE * verify:.1f} ms, against {1e3 * sum(run_s) / len(run_s):.0f} ms "
          f"to run one; table.csv identical in all: {same}")


#: cpsmc's task behind a @hydra.main of its own, as the command line defines it.
JOB_APP = """
import contextlib, io, json, sys, time
import hydra
from cpsmc.app.cli import main
from cpsmc.app.runner import run_job
from cpsmc.config.compose import CONF_DIR, register
from cpsmc.io.rundir import release_claims

register()


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
def job(cfg):
    return run_job(cfg)
"""

#: A single run through @hydra.main: behind cpsmc's preflight (``main`` without
#: ``task=``: the preflight composes, then @hydra.main twice more), or bare.
HYDRA_MAIN_APP = JOB_APP + """
if sys.argv.pop(1) == "preflight":
    main(job)
else:
    job()
"""

#: Warm: both command-line paths alternated in one process (as the test suite
#: and a notebook run the command line), round 0 not counted; prints JSON.
IN_PROCESS_APP = JOB_APP + """
work, rounds = sys.argv[1], int(sys.argv[2])
times = {"one composition": [], "preflight, then @hydra.main": []}
for i in range(rounds + 1):
    for name, task in (("one composition", run_job), ("preflight, then @hydra.main", None)):
        argv = ["duration=1", f"hydra.run.dir={work}/{i}-{len(times[name])}-{task is None}"]
        sys.argv = ["run.py", *argv]
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            main(job, argv, task=task)
        if i:
            times[name].append(time.perf_counter() - t0)
        release_claims()
print(json.dumps(times))
"""


def single(repeat: int) -> None:
    work = Path(tempfile.mkdtemp(prefix="bench-single-"))
    app = work / "hydra_main.py"
    app.write_text(HYDRA_MAIN_APP)
    runs = {"cpsmc command (one composition)": [], "preflight, then @hydra.main": [],
            "plain @hydra.main, no preflight": []}
    commands = list(zip(runs, ([*RUN], [sys.executable, str(app), "preflight"], [sys.executable, str(app), "bare"])))
    for i in range(max(repeat, 5) + 1):  # round 0 warms the compiled-kernel cache, not counted
        for name, command in commands:
            t0 = time.perf_counter()
            subprocess.run([*command, "duration=1", f"hydra.run.dir={work / f'{i}-{len(runs[name])}-{hash(name)}'}"],
                           cwd=work, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            if i:
                runs[name].append(time.perf_counter() - t0)
    warm_app = work / "in_process.py"
    warm_app.write_text(IN_PROCESS_APP)
    out = subprocess.run([sys.executable, str(warm_app), str(work / "warm"), str(max(repeat, 5) * 2)], cwd=work,
                         check=True, capture_output=True, text=True).stdout
    warm = json.loads(out.strip().splitlines()[-1])

    def report(title, table, base_name):
        base = min(table[base_name])
        print(title)
        for name, values in table.items():
            print(f"  {name:34s} best {min(values):.3f} s, median {sorted(values)[len(values) // 2]:.3f} s"
                  f"  ({min(values) / base:.2f}x {base_name}, best of {len(values)})")

    report("A single run (duration=1), a new process each, start to finish:", runs, "preflight, then @hydra.main")
    report("The same command line in one warm process:", warm, "preflight, then @hydra.main")


def montecarlo(draws: int) -> None:
    work = Path(tempfile.mkdtemp(prefix="bench-mc-"))
    base = ["experiment=montecarlo", f"montecarlo.n={draws}", "montecarlo.controllers=[asta]", "duration=10"]
    lane_steps = draws * 10_000
    one = timed([*base, f"hydra.run.dir={work / 'one'}"], work)
    four = timed(["-m", *base, "montecarlo.shards=4", "hydra/launcher=local_parallel",
                  f"hydra.sweep.dir={work / 'four'}"], work)
    same = (work / "one" / "draws.csv").read_text() == (work / "four" / "draws.csv").read_text()
    print(f"Monte Carlo, {draws:,} draws x 10 s at 1 ms, ASTA ({lane_steps:.2e} lane-steps):")
    print(f"  1 shard (one process):           {one:6.1f} s  {lane_steps / one / 1e6:6.2f} M lane-steps/s")
    print(f"  4 shards, local_parallel:        {four:6.1f} s  {lane_steps / four / 1e6:6.2f} M lane-steps/s"
          f"  ({one / four:.2f}x; draws.csv identical: {same})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--draws", type=int, default=100_000)
    parser.add_argument("--only", choices=("startup", "single", "montecarlo"))
    args = parser.parse_args()
    if args.only in (None, "startup"):
        startup(args.repeat)
    if args.only in (None, "single"):
        single(args.repeat)
    if args.only in (None, "montecarlo"):
        montecarlo(args.draws)


if __name__ == "__main__":
    main()
