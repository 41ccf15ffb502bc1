"""Benchmark: sweeps beyond one process (issue 16).

1. ``-m experiment=table1`` end to end (the command, from its start to the
   report written), best of ``--repeat``, from an empty results store, with
   and without the compositions kept from the command before, against the
   baseline :data:`BASELINE`; then the same sweep re-run with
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


#: The baseline: each job composed by Hydra's launcher (no preflight hand-over),
#: no composition kept between commands, figures drawn one after another in
#: the sweep's process: how the sweep ran before issue 16's part 3.
BASELINE = {"CPSMC_PRECOMPOSE": "0", "CPSMC_COMPOSE_CACHE": "0", "CPSMC_FIGURE_WORKERS": "0"}


def startup(repeat: int) -> None:
    """A first run starts from an empty results store (every job simulated,
    every figure drawn) with the compositions kept from the command before
    (``cpsmc.compose_cache``, like numba's kernels); "nothing kept" also
    composes every job afresh; the baseline is :data:`BASELINE`. All three
    alternate, round by round; the re-run reuses every job."""
    import shutil

    work = Path(tempfile.mkdtemp(prefix="bench-sweeps-"))
    store = work / "store"

    def first(name: str, env: dict | None = None) -> float:
        shutil.rmtree(store, ignore_errors=True)
        return timed(["-m", "experiment=table1", f"sweep.store={store}", f"hydra.sweep.dir={work / name}"], work, env)

    first("warm-up")  # the compositions of these very overrides are kept from here on
    fresh, cold, baseline = [], [], []
    for i in range(repeat):
        fresh.append(first(f"fresh{i}"))
        cold.append(first(f"cold{i}", {"CPSMC_COMPOSE_CACHE": "0"}))
        baseline.append(first(f"base{i}", BASELINE))
    first("fresh")  # the store the re-runs reuse
    reused = [timed(["-m", "experiment=table1", "sweep.reuse=true", f"sweep.store={store}",
                     f"hydra.sweep.dir={work / f'reused{i}'}"], work) for i in range(repeat + 1)][1:]
    jobs = [json.loads(p.read_text()) for p in (work / "reused0").glob("*/metrics.json")]
    assert len(jobs) == 9 and all(j.get("reused_from") for j in jobs), "the re-run simulated something"
    same = all((work / "fresh" / "table.csv").read_text() == (work / d / "table.csv").read_text()
               for d in ("reused0", "fresh0", "cold0", "base0"))
    figures_same = all((work / "fresh0" / f.name).read_bytes() == f.read_bytes()
                       for f in (work / "base0").glob("fig_*.png"))

    def runs(values):
        return f"best {min(values):.2f} s of {', '.join(f'{t:.2f}' for t in values)}"

    print(f"-m experiment=table1, end to end:      {runs(fresh)}  (target <= 3 s: "
          f"{'met' if min(fresh) <= 3 else 'NOT met'}; first run / baseline: {min(fresh) / min(baseline):.2f})")
    print(f"  nothing kept (every job composed):  {runs(cold)}  (/ baseline: {min(cold) / min(baseline):.2f})")
    print(f"  baseline (before part 3):            {runs(baseline)}")
    print(f"  re-run, every job reused:            {runs(reused)}  (target <= 2 s: "
          f"{'met' if min(reused) <= 2 else 'NOT met'}; / baseline: {min(reused) / min(baseline):.2f})")
    print(f"  table.csv identical in all: {same}; figures identical to the baseline's: {figures_same}")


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
