"""Benchmark: ``python experiments/run.py -m experiment=table1`` end to end (issue 3).

Prints the wall time of the whole sweep (9 runs, logs, tables, figures) as a user
runs it, then a breakdown measured in this process on the same 9 configs:
simulation alone, simulation + MCAP logging, and the report; Hydra start-up and
per-job overhead are the rest. The logging/simulation ratio is printed per run.

    python benchmarks/bench_table1.py
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cpsmc.build import build
from cpsmc.config import compose
from cpsmc.recorder import RunRecorder
from cpsmc.report import report

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        sweep = Path(tmp) / "sweep"
        cmd = [sys.executable, str(ROOT / "experiments" / "run.py"), "-m", "experiment=table1",
               f"hydra.sweep.dir={sweep}"]
        subprocess.run(cmd, check=True, capture_output=True, timeout=600)  # warm caches
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, timeout=600)
        total = time.perf_counter() - t0
        print(f"table1 sweep end to end: {total:.2f} s wall (target <= 15 s)")

        sim_total = log_total = 0.0
        for ctrl in ("fosmc", "sta", "asta"):
            for scen in ("nominal", "uncertainty", "disturbance"):
                overrides = ["experiment=table1", f"controller={ctrl}", f"scenario={scen}"]
                exp = build(compose(overrides))
                t = time.perf_counter()
                exp.run()
                sim = time.perf_counter() - t
                exp = build(compose(overrides))
                rec = RunRecorder(Path(tmp) / "bench.mcap", "bench: true\n", overrides, 0)
                t = time.perf_counter()
                result = exp.run(sink=rec.write_rows)
                rec.close(result.metrics)
                both = time.perf_counter() - t
                sim_total += sim
                log_total += both - sim
                print(f"  {ctrl:5s} {scen:11s}: simulation {sim * 1e3:6.1f} ms, logging "
                      f"{(both - sim) * 1e3:6.1f} ms ({(both - sim) / sim:.1f}x simulation), "
                      f"{len(result.log)} rows x 2 topics")
        t = time.perf_counter()
        report(sweep)
        rep = time.perf_counter() - t
        rest = total - sim_total - log_total - rep
        print(f"breakdown: simulation {sim_total:.2f} s, logging {log_total:.2f} s, report {rep:.2f} s, "
              f"Hydra start-up and job overhead {rest:.2f} s")


if __name__ == "__main__":
    main()
