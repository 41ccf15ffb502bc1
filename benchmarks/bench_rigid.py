"""Benchmark: real-time factor of the rigid-body cart (plant=pymunk) with the
controller in the loop at a 1 ms physics step (issue 4; target >= 20x).

Runs the Table 2 setup (ASTA at 100 Hz, DC-motor drivetrain, 10 s) as
``experiments/run.py`` would, without the log, best of 3; then the same with
the MCAP log, in the same run.

    python benchmarks/bench_rigid.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from cpsmc.config.build import build
from cpsmc.config.compose import compose
from cpsmc.io.recorder import RunRecorder

REPEATS = 3
OVERRIDES = ["experiment=table2", "controller=asta"]


def timed(log_path: Path | None = None) -> tuple[float, float]:
    exp = build(compose(OVERRIDES))
    rec = RunRecorder(log_path, "bench: true\n", OVERRIDES, 0, extra_channels=exp.log_channels()) \
        if log_path else None
    t = time.perf_counter()
    result = exp.run(sink=rec.write_rows if rec else None)
    if rec:
        rec.close(result.metrics)
    return time.perf_counter() - t, result.metrics["duration_s"]


def main() -> None:
    timed()  # warm numba and pymunk
    wall, sim = min(timed() for _ in range(REPEATS))
    print(f"rigid-body cart + ASTA at 100 Hz, 1 ms step: {sim:.1f} s simulated in {wall:.3f} s wall "
          f"-> real-time factor {sim / wall:.0f}x (target >= 20x)")
    with tempfile.TemporaryDirectory() as tmp:
        wall_log, _ = min(timed(Path(tmp) / "b.mcap") for _ in range(REPEATS))
    print(f"  with the MCAP log: real-time factor {sim / wall_log:.0f}x")


if __name__ == "__main__":
    main()
