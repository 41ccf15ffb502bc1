"""Benchmark: a 24-run sweep on the joblib launcher (hydra/launcher=local_parallel,
every core) against Hydra's basic launcher, measured in the same run (issue 6;
target >= 1.7x on 2 cores, for 16 runs). The runs are rigid-body Table 2 runs, 10 s each.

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
           "controller=fosmc,sta,asta,lqr", "scenario=nominal,uncertainty,disturbance", "seed=0,1",
           *launcher_args, f"hydra.sweep.dir={tmp}"]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, timeout=900)
    return time.perf_counter() - t


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        sweep([], Path(tmp) / "warm")
        basic = sweep([], Path(tmp) / "basic")
        joblib = sweep(["hydra/launcher=local_parallel"], Path(tmp) / "joblib")
    print(f"24-run sweep: basic launcher {basic:.1f} s, joblib on {os.cpu_count()} cores {joblib:.1f} s "
          f"-> {basic / joblib:.2f}x (target >= 1.7x)")


if __name__ == "__main__":
    main()
