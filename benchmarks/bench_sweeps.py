"""Benchmark: sweeps beyond one process.

1. ``-m experiment=table1`` end to end (the command, from its start to the
   report written), from an empty results store and no state kept between
   commands, against **Hydra's floor** measured in the same run: a bare
   ``@hydra.main`` app over cpsmc's own ``conf/`` (schemas registered, the
   task does nothing, no report callback) swept over the same nine jobs with
   Hydra's basic sweeper and launcher; then the same sweep re-run with
   ``sweep.reuse=true`` against a store that holds every job (nothing is
   simulated; every entry verified by SHA-256). The three alternate, round by
   round; best of ``--repeat`` each. Targets: table1 <= 1.5x the floor, the
   fully reused re-run <= 1.0x. Also: the reuse verification cost per job
   (hashing its files) beside the time to run it.
2. Monte Carlo, ``--draws`` (default 100,000) draws x 10 s at dt = 1 ms for
   one controller (ASTA): one shard (one process) against 4 shards on
   ``hydra/launcher=local_parallel`` (joblib, every core), in the same run;
   lane-steps per second of each, wall clock of the whole command.

    python benchmarks/bench_sweeps.py [--repeat 3] [--draws 100000] [--only startup|montecarlo]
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
    print(f"  reuse verification: {1e3 * verify:.1f} ms per job (hashing its files) against "
          f"{1e3 * sum(run_s) / len(run_s):.0f} ms to run one; table.csv identical in all: {same}")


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
    parser.add_argument("--only", choices=("startup", "montecarlo"))
    args = parser.parse_args()
    if args.only != "montecarlo":
        startup(args.repeat)
    if args.only != "startup":
        montecarlo(args.draws)


if __name__ == "__main__":
    main()
