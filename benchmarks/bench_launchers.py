"""Benchmark: a 16-run sweep on the joblib launcher (hydra/launcher=local_parallel,
every core) against Hydra's basic launcher, measured in the same run (issue 6;
target >= 1.7x on 2 cores).
The runs are rigid-body Table 2-style runs of 10 s and of 150 s each (about 0.3 s and
3.5 s of work per job). It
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
def sweep(launcher_args: list[str], tmp: Path, duration: float) -> float:
    cmd = [sys.executable, str(ROOT / "experiments" / "run.py"), "-m", "plant=pymunk",
           "controller=fosmc,sta,asta,lqr", "scenario=nominal,uncertainty,disturbance,nominal",
           f"duration={duration}",
           *launcher_args, f"hydra.sweep.dir={tmp}"]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, timeout=900)
    return time.perf_counter() - t


# Short jobs show the fixed costs (Hydra start-up, loky workers importing
# numba and pymunk, the serial report); long ones what the launcher gives.
DURATIONS = (10.0, 150.0)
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
    ceiling = parallel_ceiling()
    print(f"this machine's ceiling: two CPU-bound processes run {ceiling:.2f}x faster than one after "
          f"the other (2.00x on two free cores)")
    with tempfile.TemporaryDirectory() as tmp:
        sweep([], Path(tmp) / "warm", 1.0)
        for duration in DURATIONS:
            basic = sweep([], Path(tmp) / f"basic{duration}", duration)
            joblib = sweep(["hydra/launcher=local_parallel"], Path(tmp) / f"joblib{duration}", duration)
            print(f"16-run sweep of {duration:g} s rigid-body runs: basic launcher {basic:.1f} s, joblib on "
                  f"{os.cpu_count()} cores {joblib:.1f} s -> {basic / joblib:.2f}x (target >= 1.7x)")


if __name__ == "__main__":
    main()
