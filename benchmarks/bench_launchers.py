"""Benchmark: a 16-run sweep on the joblib launcher (hydra/launcher=local_parallel,
every core) against Hydra's basic launcher, measured in the same run (issue 6;
target >= 1.7x on 2 cores).
The runs are rigid-body Table 2-style runs of 60 s each (about 1.5 s of work per job). It
also measures the machine's own ceiling: two CPU-bound processes at once against
one after the other.

    python benchmarks/bench_launchers.py
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
def sweep(launcher_args: list[str], tmp: Path) -> float:
    cmd = [sys.executable, str(ROOT / "experiments" / "run.py"), "-m", "plant=pymunk",
           "controller=fosmc,sta,asta,lqr", "scenario=nominal,uncertainty,disturbance,nominal",
           "duration=60",
           *launcher_args, f"hydra.sweep.dir={tmp}"]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, timeout=900)
    return time.perf_counter() - t


BURN = "s = 0\nfor i in range(20_000_000):\n    s += i\n"


def parallel_ceiling() -> float:
    """What two CPU-bound processes gain over one after another on this machine
    (2.0 on two free cores): the most any launcher can give here."""
    def burn(n: int) -> float:
        t = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-c", BURN]) for _ in range(n)]
        for p in procs:
            p.wait(timeout=300)
        return time.perf_counter() - t
    one = min(burn(1) for _ in range(2))
    two = min(burn(2) for _ in range(2))
    return 2 * one / two


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        sweep([], Path(tmp) / "warm")
        basic = sweep([], Path(tmp) / "basic")
        joblib = sweep(["hydra/launcher=local_parallel"], Path(tmp) / "joblib")
    ceiling = parallel_ceiling()
    print(f"16-run sweep: basic launcher {basic:.1f} s, joblib on {os.cpu_count()} cores {joblib:.1f} s "
          f"-> {basic / joblib:.2f}x (target >= 1.7x)")
    print(f"this machine's ceiling: two CPU-bound processes run {ceiling:.2f}x faster than one after "
          f"the other (2.00x on two free cores); the launcher reaches {basic / joblib / ceiling:.0%} of it")


if __name__ == "__main__":
    main()
