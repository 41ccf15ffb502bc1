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
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RUN = [sys.executable, str(ROOT / "experiments" / "run.py")]


def timed(args: list[str], cwd: Path) -> float:
    t0 = time.perf_counter()
    subprocess.run([*RUN, *args], cwd=cwd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def startup(repeat: int) -> None:
    work = Path(tempfile.mkdtemp(prefix="bench-sweeps-"))
    fresh = [timed(["-m", "experiment=table1", f"sweep.store={work / 'store'}",
                    f"hydra.sweep.dir={work / f'fresh{i}'}"], work) for i in range(repeat)]
    reused = [timed(["-m", "experiment=table1", "sweep.reuse=true", f"sweep.store={work / 'store'}",
                     f"hydra.sweep.dir={work / f'reused{i}'}"], work) for i in range(repeat)]
    jobs = [json.loads(p.read_text()) for p in (work / "reused0").glob("*/metrics.json")]
    assert len(jobs) == 9 and all(j.get("reused_from") for j in jobs), "the re-run simulated something"
    same = (work / "fresh0" / "table.csv").read_text() == (work / "reused0" / "table.csv").read_text()
    print(f"-m experiment=table1, end to end: best {min(fresh):.2f} s of {', '.join(f'{t:.2f}' for t in fresh)}"
          f"  (target <= 3 s: {'met' if min(fresh) <= 3 else 'NOT met'})")
    print(f"  re-run, every job reused:       best {min(reused):.2f} s of {', '.join(f'{t:.2f}' for t in reused)}"
          f"  (target <= 2 s: {'met' if min(reused) <= 2 else 'NOT met'}); table.csv identical: {same}")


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
