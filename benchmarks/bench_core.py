"""Benchmark: the analytic closed loop (issue 2).

One 10 s closed-loop ASTA run on the printed model at step 1e-4 s with the
controller every step (100,000 steps), through the fused compiled engine,
against a plain ``scipy.integrate.solve_ivp``-per-control-period loop of the
same sampled closed loop, both measured in this run. Accuracy: final states
against a step-1e-6 RK4 reference of the same loop. The scipy loop is timed
over the first ``--scipy-seconds`` of simulated time (its per-step cost is
constant) to keep the benchmark short.

    python benchmarks/bench_core.py
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.integrate import solve_ivp

from cpsmc.config.build import build
from cpsmc.config.compose import compose

OVERRIDES = ["controller=asta", "plant.model=paper", "plant.dt=1e-4"]


def fused_run(duration: float, dt: float = 1e-4, Ts: float = 1e-4):
    exp = build(compose(OVERRIDES + [f"duration={duration}", f"plant.dt={dt}",
                                     f"controller.Ts={Ts}", "log.max_rate_hz=1"]))
    t0 = time.perf_counter()
    result = exp.run()
    return time.perf_counter() - t0, exp.plant.state, result


def scipy_run(duration: float, rtol: float, atol: float):
    exp = build(compose(OVERRIDES + [f"duration={duration}"]))
    model, ctrl = exp.design_model, exp.controller
    x = exp.plant.state
    Ts = exp.settings.Ts
    n = int(round(duration / Ts))
    t0 = time.perf_counter()
    for k in range(n):
        u = ctrl.update(x)
        sol = solve_ivp(lambda t, s: model.derivatives(s, u), (k * Ts, (k + 1) * Ts), x,
                        rtol=rtol, atol=atol)
        x = sol.y[:, -1]
    return time.perf_counter() - t0, x


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scipy-seconds", type=float, default=0.5)
    args = ap.parse_args()

    fused_run(0.1)  # compile / load the numba cache outside the timing
    times = [fused_run(10.0)[0] for _ in range(5)]
    best = min(times)
    steps = 100_000
    print(f"fused engine, 10 s ASTA at dt=1e-4: {best * 1e3:.1f} ms per run (best of 5), "
          f"{steps / best / 1e6:.2f} M steps/s")

    T = args.scipy_seconds
    _, x_ours, _ = fused_run(T)
    _, x_ref, _ = fused_run(T, dt=1e-6)
    t_ours = min(fused_run(T)[0] for _ in range(5))
    err_ours = np.max(np.abs(x_ours - x_ref))
    for rtol, atol in ((1e-6, 1e-9), (1e-9, 1e-12)):
        t_scipy, x_scipy = scipy_run(T, rtol, atol)
        err_scipy = np.max(np.abs(x_scipy - x_ref))
        print(f"solve_ivp per period (RK45 rtol={rtol:g}) over {T:g} s: {t_scipy:.2f} s, "
              f"final-state error {err_scipy:.2e}; ours {t_ours * 1e3:.2f} ms, error {err_ours:.2e}; "
              f"speed-up {t_scipy / t_ours:.0f}x")


if __name__ == "__main__":
    main()
