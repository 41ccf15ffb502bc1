"""Benchmark: ``python experiments/run.py -m experiment=table1`` end to end (issue 3).

Prints the wall time of the whole sweep (9 runs, logs, tables, figures) as a user
runs it, then a breakdown measured in this process on the same 9 configs
(best of 3): simulation alone, simulation + MCAP logging (with and without
the background writer thread, and with mcap's public ``add_message`` per
record instead of :class:`cpsmc.io.mcap_private.BatchWriter`'s block append,
the one use of mcap's private writer state), and the report; Hydra start-up
and per-job overhead are the rest. The logging/simulation ratio is printed per run.

    python benchmarks/bench_table1.py
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cpsmc.analysis.report import report
from cpsmc.config.build import build
from cpsmc.config.compose import compose
from cpsmc.io.mcap_private import BatchWriter
from cpsmc.io.recorder import RunRecorder

ROOT = Path(__file__).resolve().parent.parent


REPEATS = 3


def _timed_run(overrides: list[str], log_path: Path | None = None, background: bool = True) -> float:
    """Wall time (s) of one run's simulation, with MCAP logging if log_path is given."""
    exp = build(compose(overrides))
    rec = RunRecorder(log_path, "bench: true\n", overrides, 0, background=background) if log_path else None
    t = time.perf_counter()
    result = exp.run(sink=rec.write_rows if rec else None)
    if rec:
        rec.close(result.metrics)
    return time.perf_counter() - t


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

        sim_total = log_total = sync_total = public_total = 0.0
        ratios = []
        for ctrl in ("fosmc", "sta", "asta"):
            for scen in ("nominal", "uncertainty", "disturbance"):
                overrides = ["experiment=table1", f"controller={ctrl}", f"scenario={scen}"]
                sim = min(_timed_run(overrides) for _ in range(REPEATS))
                both = min(_timed_run(overrides, Path(tmp) / "bench.mcap") for _ in range(REPEATS))
                sync = min(_timed_run(overrides, Path(tmp) / "bench.mcap", background=False)
                           for _ in range(REPEATS))
                fast, BatchWriter.fast = BatchWriter.fast, False
                try:
                    public = min(_timed_run(overrides, Path(tmp) / "bench.mcap", background=False)
                                 for _ in range(REPEATS))
                finally:
                    BatchWriter.fast = fast
                sim_total += sim
                log_total += both - sim
                sync_total += sync - sim
                public_total += public - sim
                ratios.append((both - sim) / sim)
                print(f"  {ctrl:5s} {scen:11s}: simulation {sim * 1e3:6.1f} ms, logging "
                      f"{(both - sim) * 1e3:6.1f} ms ({(both - sim) / sim:.2f}x simulation; "
                      f"{(sync - sim) / sim:.2f}x without the writer thread, "
                      f"{(public - sim) / sim:.2f}x with mcap's public add_message)")
        print(f"logging / simulation: median {statistics.median(ratios):.2f}x, worst {max(ratios):.2f}x "
              f"(target <= 1x: logging at most doubles a run's simulation time), best of {REPEATS}")
        print(f"mcap's public add_message per record takes {public_total / max(sync_total, 1e-9):.2f}x "
              f"the logging time of the block append, both without the writer thread "
              f"(BatchWriter.fast={BatchWriter.fast}; the private path stays only while this is > 1)")
        t = time.perf_counter()
        report(sweep)
        rep = time.perf_counter() - t
        rest = total - sim_total - log_total - rep
        print(f"breakdown: simulation {sim_total:.2f} s, logging {log_total:.2f} s, report {rep:.2f} s, "
              f"Hydra start-up and job overhead {rest:.2f} s")


if __name__ == "__main__":
    main()
