"""Benchmark: sweeps beyond one process (issue 16).

1. ``-m experiment=table1`` end to end (the command, from its start to the
   report written), best of ``--repeat``; then the same sweep re-run with
   ``sweep.reuse=true`` against a store that holds every job (nothing is
   simulated). Targets: <= 3 s and <= 2 s.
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


def startup(repeat: int) -> None:
    """A first run has a store of its own (nothing in it: every job and figure
    computed); the baseline, alternated with it, composes every job in Hydra's
    launcher as Hydra alone does (CPSMC_PRECOMPOSE=0)."""
    work = Path(tempfile.mkdtemp(prefix="bench-sweeps-"))
    fresh, baseline = [], []
    for i in range(repeat):
        fresh.append(timed(["-m", "experiment=table1", f"sweep.store={work / f'store{i}'}",
                            f"hydra.sweep.dir={work / f'fresh{i}'}"], work))
        baseline.append(timed(["-m", "experiment=table1", f"sweep.store={work / f'base-store{i}'}",
                               f"hydra.sweep.dir={work / f'base{i}'}"], work, {"CPSMC_PRECOMPOSE": "0"}))
    reused = [timed(["-m", "experiment=table1", "sweep.reuse=true", f"sweep.store={work / 'store0'}",
                     f"hydra.sweep.dir={work / f'reused{i}'}"], work) for i in range(repeat)]
    jobs = [json.loads(p.read_text()) for p in (work / "reused0").glob("*/metrics.json")]
    assert len(jobs) == 9 and all(j.get("reused_from") for j in jobs), "the re-run simulated something"
    same = (work / "fresh0" / "table.csv").read_text() == (work / "reused0" / "table.csv").read_text()

    def runs(values):
        return f"best {min(values):.2f} s of {', '.join(f'{t:.2f}' for t in values)}"

    print(f"-m experiment=table1, end to end:      {runs(fresh)}  (target <= 3 s: "
          f"{'met' if min(fresh) <= 3 else 'NOT met'})")
    print(f"  baseline, each job composed by Hydra: {runs(baseline)}  (first run / baseline: "
          f"{min(fresh) / min(baseline):.2f})")
    print(f"  re-run, every job reused:             {runs(reused)}  (target <= 2 s: "
          f"{'met' if min(reused) <= 2 else 'NOT met'}); table.csv identical: {same}")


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
