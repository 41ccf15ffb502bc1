"""Benchmark: what a remembered composition saves (cpsmc.config.composition_memo).

1. ``gymnasium.make("cpsmc/CartPole-v0")`` eight times, as a SyncVectorEnv
   of eight envs does: the first make (its config composed by Hydra) against
   the median of the seven after it (remembered).
2. ``cpsmc.config.compose.compose`` for 12 override lists of the kinds the
   Python API, the Gymnasium environments and the studies compose: each
   composed the first time (Hydra composes; the baseline, measured in this
   run) and then again (the memo's key is computed again and a copy of the
   remembered composition returned); the median of each and their ratio.
3. The memo's key alone (every file of the search path hashed, every
   ConfigStore node digested): what a composition that is not remembered
   pays for the memo.

    python benchmarks/bench_compose.py
"""

from __future__ import annotations

import statistics
import time

OVERRIDES = [[], ["controller=asta"], ["controller=sta", "scenario=uncertainty"],
             ["controller=fosmc", "scenario=disturbance"], ["plant=pymunk", "controller=asta"],
             ["hal=can"], ["experiment=table1", "controller=asta"], ["experiment=montecarlo", "montecarlo.n=8"],
             ["plant.model=upright", "seed=3"], ["plant.model=upright", "controller=lqr"], ["duration=3", "seed=4"],
             ["controller=asta", "plant.dt=1e-3", "controller.Ts=0.01"]]


def seconds(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> None:
    import gymnasium
    from hydra import initialize_config_dir

    import cpsmc.gym  # noqa: F401  (registers cpsmc/CartPole-v0)
    from cpsmc.config import compose as module

    module.compose(["seed=12345"])  # imports, schemas and plug-ins registered: not part of any figure
    makes = [seconds(lambda: gymnasium.make("cpsmc/CartPole-v0").close()) for _ in range(8)]
    rest = statistics.median(makes[1:])
    print(f"gymnasium.make x8 (ms): first {makes[0] * 1e3:.1f}, the others' median {rest * 1e3:.1f}"
          f" -> {makes[0] / rest:.1f}x faster")
    first = [seconds(lambda o=o: module.compose(o)) for o in OVERRIDES]
    again = [seconds(lambda o=o: module.compose(o)) for o in OVERRIDES]
    with initialize_config_dir(config_dir=str(module.CONF_DIR), version_base="1.3"):
        key = [seconds(lambda o=o: module.MEMO.key("config", o)) for o in OVERRIDES]
    miss, hit, keyed = (statistics.median(v) * 1e3 for v in (first, again, key))
    print(f"compose, {len(OVERRIDES)} override lists (median ms): composed {miss:.1f}, remembered {hit:.1f}"
          f" -> {miss / hit:.1f}x faster")
    print(f"the memo's key alone: {keyed:.1f} ms ({keyed / miss:.1%} of a composition)")


if __name__ == "__main__":
    main()
