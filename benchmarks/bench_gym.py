"""Benchmark: the Gymnasium vector environment (issue 15).

Environment-steps per second of ``gymnasium.make_vec("cpsmc/CartPole-v0",
num_envs=N)`` with 1, 64 and 1024 environments at dt = 1e-3 s with an action
every step (Ts = dt), random actions, next-step autoreset included; beside
Gymnasium's own ``CartPole-v1`` vector environment (NumPy, explicit Euler,
discrete actions) measured in the same run with the same N. Best of 3 runs of
``--steps`` vector steps each. Target: >= 1 M environment-steps/s at 1024.

    python benchmarks/bench_gym.py [--steps 2000]
"""

from __future__ import annotations

import argparse
import time

import gymnasium
import numpy as np

import cpsmc.gym  # noqa: F401  (registers cpsmc/CartPole-v0)

COUNTS = (1, 64, 1024)
TARGET_1024 = 1e6


def steps_per_second(envs, actions: np.ndarray, steps: int) -> float:
    envs.reset(seed=0)
    for a in actions[:50]:  # warm: kernels loaded, threads started
        envs.step(a)
    best = 0.0
    for _ in range(3):
        envs.reset(seed=0)
        t0 = time.perf_counter()
        for k in range(steps):
            envs.step(actions[k % len(actions)])
        best = max(best, envs.num_envs * steps / (time.perf_counter() - t0))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="vector steps per timed run")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print(f"{'envs':>6} {'cpsmc env-steps/s':>18} {'CartPole-v1':>14} {'ratio':>7}")
    ours_1024 = 0.0
    for n in COUNTS:
        ours = gymnasium.make_vec("cpsmc/CartPole-v0", num_envs=n, dt=1e-3, Ts=1e-3)
        theirs = gymnasium.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point")
        a_ours = rng.uniform(-30.0, 30.0, (256, n, 1))
        a_theirs = rng.integers(0, 2, (256, n))
        s_ours = steps_per_second(ours, a_ours, args.steps)
        s_theirs = steps_per_second(theirs, a_theirs, args.steps)
        print(f"{n:>6} {s_ours:>18,.0f} {s_theirs:>14,.0f} {s_ours / s_theirs:>7.2f}")
        if n == 1024:
            ours_1024 = s_ours
        ours.close()
        theirs.close()
    verdict = "met" if ours_1024 >= TARGET_1024 else "NOT met"
    print(f"target >= {TARGET_1024:,.0f} env-steps/s at 1024 envs: {verdict} ({ours_1024:,.0f})")
    print("(cpsmc: RK4 on the nonlinear model with metric integrals per step; "
          "CartPole-v1: one explicit Euler step, no metrics)")


if __name__ == "__main__":
    main()
