"""Benchmark: laws through the controller contract (issue 12).

1. Fused single run, 10 s at dt = 1e-4 with the controller every step
   (100,000 steps), best of 5, for cpsmc's ASTA, the two laws added through
   the contract and the example plug-in (examples/cpsmc-powerrate, if
   installed); beside the floor measured in the same run: the same steps of
   the plant kernel alone (RK4 + metrics, no controller, no log).
   Targets: >= 4.5 M steps/s (the built-in engine before the contract), aim 8 M.
2. Batched Monte Carlo, 10,000 lanes x 10 s at dt = 1e-3 (upright model, the
   law every step): lane-steps per second; target >= 5 M for a plug-in law.
3. A new law's kernels: first-run compile (fresh cache directory) and the
   cached start of a new process, each in its own subprocess.
4. The distributions that provide a plug-in's top-level name, which the
   results store and the kernel cache ask for each plug-in class they hash
   (cpsmc.common.importlib_private.distributions_of), beside the baseline of
   importlib.metadata.packages_distributions() measured in the same run.

    python benchmarks/bench_plugin.py
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from cpsmc.config.build import build
from cpsmc.config.compose import compose
from cpsmc.controllers import CONTROLLERS
from cpsmc.core.metrics import MetricsAccumulator
from cpsmc.core.model import CartPoleModel, CartPoleParams
from cpsmc.engine.batch import run_batch
from cpsmc.numerics import kernels

LAWS = [n for n in ("asta", "fosmc_bl", "twisting", "powerrate") if n in CONTROLLERS]


def fused_seconds(name: str) -> float:
    exp = build(compose([f"controller={name}", "duration=10", "plant.dt=1e-4", "log.max_rate_hz=1"]))
    exp.run()  # warm: load the cached kernels
    best = np.inf
    for _ in range(5):
        exp = build(compose([f"controller={name}", "duration=10", "plant.dt=1e-4", "log.max_rate_hz=1"]))
        t = time.perf_counter()
        exp.run()
        best = min(best, time.perf_counter() - t)
    return best


def floor_seconds(steps: int = 100_000) -> float:
    P = CartPoleModel(CartPoleParams(), "paper").packed()[None, :]
    k0 = np.zeros(1, dtype=np.int64)
    f = np.zeros(1)
    acc = MetricsAccumulator(1e-4)
    x = np.array([0.1, 0, 0, 0])
    kernels.plant_advance(x, 0, 10, 1e-4, k0, P, f, 0.0, acc.acc, 0.005, np.pi / 2, np.inf)
    best = np.inf
    for _ in range(5):
        x = np.array([0.1, 0, 0, 0])
        t = time.perf_counter()
        for k in range(0, steps, 1000):  # a Python call per 1000 steps: negligible
            kernels.plant_advance(x, k, 1000, 1e-4, k0, P, f, 0.0, acc.acc, 0.005, np.pi / 2, np.inf)
        best = min(best, time.perf_counter() - t)
    return best


def batch_rate(name: str, n: int = 10_000) -> float:
    exp = build(compose([f"controller={name}", "plant.model=upright", "plant.dt=1e-3", "duration=10"]))
    rng = np.random.default_rng(0)
    X0 = np.zeros((n, 4))
    X0[:, 0] = rng.uniform(-0.2, 0.2, n)
    P = np.array([CartPoleModel(CartPoleParams(M=M), "upright").packed() for M in rng.uniform(0.7, 1.3, n)])
    k0 = np.zeros(1, dtype=np.int64)
    s = exp.settings
    run_batch(exp.controller, X0[:8], k0, P[:8, None], 0.0, s.dt, 100)
    t = time.perf_counter()
    result = run_batch(exp.controller, X0, k0, P[:, None], 0.0, s.dt, s.n_steps)
    return float(result.steps.sum()) / (time.perf_counter() - t)


COMPILE_SCRIPT = """
import time
t = time.perf_counter()
from cpsmc.config.build import build
from cpsmc.config.compose import compose
exp = build(compose(["controller=twisting", "duration=0.01"]))
t_build = time.perf_counter()
exp.run()
t_run = time.perf_counter()
print(f"{t_build - t:.2f} {t_run - t_build:.2f}")
"""


def compile_times() -> tuple[str, str]:
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "CPSMC_CACHE_DIR": cache}
        out = []
        for _ in range(2):
            r = subprocess.run([sys.executable, "-c", COMPILE_SCRIPT], env=env, capture_output=True,
                               text=True, check=True, timeout=600)
            out.append(r.stdout.strip().splitlines()[-1])
    return out[0], out[1]


def provider_seconds() -> tuple[str, float, float]:
    """(the name asked for, packages_distributions().get, distributions_of), best of 5 each."""
    from importlib.metadata import packages_distributions

    from cpsmc.common.importlib_private import distributions_of

    top = "cpsmc_powerrate" if "powerrate" in CONTROLLERS else "cpsmc"
    times = []
    for ask in (lambda: packages_distributions().get(top, []), lambda: distributions_of(top)):
        best = np.inf
        for _ in range(5):
            t = time.perf_counter()
            ask()
            best = min(best, time.perf_counter() - t)
        times.append(best)
    return top, times[0], times[1]


def main() -> None:
    steps = 100_000
    floor = floor_seconds(steps)
    print(f"floor (plant kernel alone, RK4 + metrics): {steps / floor / 1e6:.1f} M steps/s")
    for name in LAWS:
        best = fused_seconds(name)
        print(f"fused {name:10s} 10 s at dt=1e-4: {best * 1e3:6.1f} ms, {steps / best / 1e6:5.2f} M steps/s "
              f"(target >= 4.5 M, aim 8 M), {best / floor:.2f}x the floor")
    for name in LAWS:
        print(f"batched {name:10s} 10,000 lanes x 10 s at dt=1e-3: {batch_rate(name) / 1e6:5.1f} M lane-steps/s "
              "(target >= 5 M)")
    first, cached = compile_times()
    b1, r1 = first.split()
    b2, r2 = cached.split()
    print(f"a new law's kernels (twisting), fresh cache: build {b1} s + first run {r1} s; "
          f"next process: build {b2} s + first run {r2} s")
    top, whole, one = provider_seconds()
    print(f"the distributions of {top}: packages_distributions {whole * 1e3:.0f} ms, "
          f"distributions_of {one * 1e3:.1f} ms ({whole / one:.0f}x faster)")


if __name__ == "__main__":
    main()
