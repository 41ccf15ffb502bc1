"""Benchmark: batched Monte Carlo (issue 6).

1. 10,000 draws x 10 s at step 1e-3 for one controller (ASTA, continuous, upright
   model), through cpsmc.engine.batch on all cores: wall time (target <= 20 s) and
   lane-steps per second (target >= 5 million).
2. The same closed loop per lane against solve_ivp (RK45, one call per control
   period, rtol 1e-8), measured in this run over 0.5 s of one lane and scaled
   per closed-loop second: target >= 100x faster.

    python benchmarks/bench_montecarlo.py
"""

from __future__ import annotations

import time

import numpy as np
from scipy.integrate import solve_ivp

from cpsmc.config.build import build
from cpsmc.config.compose import compose
from cpsmc.core.model import CartPoleModel, CartPoleParams
from cpsmc.engine.batch import run_batch

OVERRIDES = ["experiment=montecarlo", "controller=asta"]
N = 10_000


def lanes(n: int, rng: np.random.Generator):
    X0 = np.zeros((n, 4))
    X0[:, 0] = rng.uniform(-0.3, 0.3, n)
    P = np.array([CartPoleModel(CartPoleParams(m=0.25 * a, M=b, l=0.45 * c), "upright").packed()
                  for a, b, c in zip(rng.uniform(0.5, 1.5, n), rng.uniform(0.5, 1.5, n),
                                     rng.uniform(0.8, 1.2, n))])
    return X0, P


def main() -> None:
    exp = build(compose(OVERRIDES))
    s = exp.settings
    rng = np.random.default_rng(0)
    X0, P = lanes(N, rng)
    k0 = np.zeros(1, dtype=np.int64)  # one scenario segment: no events
    run_batch(exp.controller, X0[:8], k0, P[:8, None], 0.0, s.dt, 100)  # compile / load the cache
    t = time.perf_counter()
    result = run_batch(exp.controller, X0, k0, P[:, None], 0.0, s.dt, s.n_steps)
    wall = time.perf_counter() - t
    lane_steps = float(result.steps.sum())
    print(f"Monte Carlo {N} draws x {s.duration_s:g} s at dt = {s.dt:g} s (ASTA): {wall:.2f} s wall "
          f"(target <= 20 s), {lane_steps / wall / 1e6:.1f} M lane-steps/s (target >= 5 M); "
          f"{100 * np.mean(result.status == 0):.1f} % stayed up")

    horizon = 0.5
    model, ctrl = CartPoleModel(CartPoleParams(), "upright"), exp.controller
    x = X0[0].copy()
    n = int(round(horizon / s.Ts))
    t = time.perf_counter()
    for k in range(n):
        u = ctrl.update(x)
        x = solve_ivp(lambda _t, z: model.derivatives(z, u), (k * s.Ts, (k + 1) * s.Ts), x,
                      rtol=1e-8, atol=1e-10).y[:, -1]
    scipy_per_s = (time.perf_counter() - t) / horizon
    batch_per_s = wall / (N * s.duration_s)
    print(f"per closed-loop second: batch {batch_per_s * 1e6:.1f} us, solve_ivp {scipy_per_s * 1e3:.0f} ms "
          f"-> {scipy_per_s / batch_per_s:.0f}x faster (target >= 100x)")


if __name__ == "__main__":
    main()
