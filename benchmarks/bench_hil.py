"""Benchmark: the HIL loop's timing against an in-process virtual cart on
python-can's virtual bus (issue 5).

1. ASTA at 100 Hz for 60 s (ode cart): missed deadlines (target 0), p99 period
   jitter (target <= 0.5 ms), p99 sensor-to-command latency (target <= 1 ms).
2. LQR at 1 kHz for 10 s: missed deadlines (target <= 0.1 %).

    python benchmarks/bench_hil.py [--short]     # --short: 10 s and 3 s instead
"""

from __future__ import annotations

import sys

from cpsmc.build import build
from cpsmc.config import compose
from cpsmc.hil import run_hil


def run(overrides: list[str]) -> dict:
    exp = build(compose(["hal=can", *overrides]))
    metrics, loop, _ = run_hil(exp)
    return {**loop, "status": metrics["status"]}


def main() -> None:
    short = "--short" in sys.argv
    d100, d1k = ("10", "3") if short else ("60", "10")
    a = run(["controller=asta", f"duration={d100}", "hal.can.channel=bench100"])
    print(f"100 Hz x {d100} s (ASTA, {a['status']}): {a['missed_deadlines']} missed deadlines of "
          f"{a['cycles']} (target 0), jitter p99 {a['jitter_p99_s'] * 1e3:.3f} ms (target <= 0.5), "
          f"max {a['jitter_max_s'] * 1e3:.2f} ms; latency p99 {a['latency_p99_s'] * 1e3:.3f} ms "
          f"(target <= 1), max {a['latency_max_s'] * 1e3:.2f} ms")
    b = run(["controller=lqr", f"duration={d1k}", "controller.Ts=0.001", "hal.can.channel=bench1k"])
    share = b["missed_deadlines"] / max(1, b["cycles"])
    print(f"1 kHz x {d1k} s (LQR, {b['status']}): {b['missed_deadlines']} missed of {b['cycles']} "
          f"= {100 * share:.3f} % (target <= 0.1 %), jitter p99 {b['jitter_p99_s'] * 1e3:.3f} ms, "
          f"latency p99 {b['latency_p99_s'] * 1e3:.3f} ms")


if __name__ == "__main__":
    main()
