"""Benchmark: the Gymnasium vector environment against Gymnasium's own cart-pole (issue 27).

Environment-steps per second of ``gymnasium.make_vec("cpsmc/CartPole-v0",
num_envs=N)`` at N = 1, 64 and 1024, beside Gymnasium's
``make_vec("CartPole-v1", num_envs=N, vectorization_mode="vector_entry_point")``
(NumPy, one explicit Euler step, discrete actions) measured in the same run
with the same N. Both autoreset (next step, the default) and take
pre-sampled random actions. cpsmc is timed at its default control period
(Ts = 10 ms: ten RK4 steps of dt = 1 ms per env-step) and at Ts = dt = 1 ms
(one RK4 step per env-step, the like of CartPole-v1's one Euler step). Best
of 3 runs of ``--steps`` vector steps each; the two are alternated.

Printed first: the machine's load average and the numba threads available;
per row, the thread count the environment chose (``num_threads``: measured
at construction from 256 lanes, see ``cpsmc.gym.CartPoleLanes``).
Targets: at Ts = dt, at least 1.5x CartPole-v1's env-steps/s at 64 and 1024
envs; at the default Ts, at least 1.0x.

Per row also the ``ceiling``: the ratio cpsmc could reach on the row's
threads (one below 256 lanes) if everything but the sines and cosines of its
RK4 steps took no time (four stages, a sine and a cosine of θ at each,
``Ts / dt`` steps per env-step), from their cost per lane measured here at
start-up with numba's own ``math`` calls, the functions the compiled plant
calls. A target above the ceiling cannot be met by code around those calls
on those threads; only cheaper trigonometry (vectorised, or approximated) or
a coarser integrator would.

    python benchmarks/bench_gym.py [--steps 2000]
"""

from __future__ import annotations

import argparse
import math
import os
import time

import gymnasium
import numba
import numpy as np

import cpsmc.gym  # noqa: F401  (registers cpsmc/CartPole-v0)

COUNTS = (1, 64, 1024)
TARGETS = {"Ts=dt=1ms": {64: 1.5, 1024: 1.5}, "Ts=10ms (default)": {64: 1.0, 1024: 1.0}}
#: Both settings: episodes of 1000 steps, as the id's registered max_episode_steps (1 s at Ts = dt).
SETTINGS = {"Ts=dt=1ms": {"dt": 1e-3, "Ts": 1e-3, "duration": 1.0}, "Ts=10ms (default)": {}}


@numba.njit(nogil=True)
def _rk4_trig(theta: np.ndarray, shift: float, out: np.ndarray) -> None:
    """What the trigonometry of one RK4 step costs per lane: a sine and a
    cosine at each of four stages (kernels.rk4_step's calls). The cosine's
    argument is ``t + shift``, ``shift`` = 0 known only at run time: of
    ``sin(t)`` and ``cos(t)`` LLVM would make one ``sincos`` call, which the
    plant's kernels do not get (their calls are apart)."""
    h = 5e-4
    for i in range(theta.shape[0]):
        t = theta[i]
        acc = 0.0
        for stage in range(4):
            t = t + h * acc  # each stage's angle depends on the last (no reuse across stages)
            acc = math.sin(t) + math.cos(t + shift)
        out[i] = acc


def trig_floor_s(lanes: int = 1024, repeats: int = 200) -> float:
    """Seconds per lane of the sines and cosines of one RK4 step (best of ``repeats``)."""
    theta = np.random.default_rng(1).uniform(-0.2, 0.2, lanes)
    out = np.empty(lanes)
    _rk4_trig(theta, 0.0, out)  # compile
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        _rk4_trig(theta, 0.0, out)
        best = min(best, time.perf_counter() - t0)
    return best / lanes


def timed(envs, actions: np.ndarray, steps: int) -> float:
    """Seconds for ``steps`` vector steps (after a reset)."""
    envs.reset(seed=0)
    t0 = time.perf_counter()
    for k in range(steps):
        envs.step(actions[k % len(actions)])
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="vector steps per timed run")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; {os.cpu_count()} CPUs; "
          f"numba threads available: {numba.config.NUMBA_NUM_THREADS}")
    floor = trig_floor_s()
    print(f"sines and cosines of one RK4 step: {floor * 1e9:.1f} ns per lane (the ceiling's floor)")
    print(f"{'setting':>18} {'envs':>5} {'threads':>7} {'cpsmc env-steps/s':>18} {'CartPole-v1':>13} "
          f"{'ratio':>6} {'ceiling':>7} {'target':>7}")
    misses = []
    for setting, kwargs in SETTINGS.items():
        for n in COUNTS:
            ours = gymnasium.make_vec("cpsmc/CartPole-v0", num_envs=n, vectorization_mode="vector_entry_point",
                                      **kwargs)
            theirs = gymnasium.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point")
            a_ours = rng.uniform(-30.0, 30.0, (256, n, 1))
            a_theirs = rng.integers(0, 2, (256, n))
            timed(ours, a_ours, 50)  # warm: kernels loaded, threads started
            timed(theirs, a_theirs, 50)
            best_ours = best_theirs = np.inf
            for _ in range(3):  # alternated, so that a busy moment hits both
                best_ours = min(best_ours, timed(ours, a_ours, args.steps))
                best_theirs = min(best_theirs, timed(theirs, a_theirs, args.steps))
            s_ours, s_theirs = n * args.steps / best_ours, n * args.steps / best_theirs
            ratio = s_ours / s_theirs
            target = TARGETS[setting].get(n)
            mark = "" if target is None else (f">={target:g}" + ("" if ratio >= target else " MISS"))
            if target is not None and ratio < target:
                misses.append(f"{setting} at {n} envs: {ratio:.2f}x < {target:g}x")
            lanes = ours.unwrapped.lanes  # ceiling = (threads / (n_sub · floor)) / theirs
            ceiling = lanes.num_threads / (s_theirs * lanes.n_sub * floor)
            print(f"{setting:>18} {n:>5} {lanes.num_threads:>7} {s_ours:>18,.0f} "
                  f"{s_theirs:>13,.0f} {ratio:>6.2f} {ceiling:>7.2f} {mark:>7}")
            ours.close()
            theirs.close()
    print("targets: " + ("all met" if not misses else "NOT met: " + "; ".join(misses)))
    print("(cpsmc: RK4 on the nonlinear model with metric integrals per step; "
          "CartPole-v1: one explicit Euler step, no metrics)")


if __name__ == "__main__":
    main()
