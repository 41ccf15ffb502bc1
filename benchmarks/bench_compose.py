"""Benchmark: what a remembered composition saves (cpsmc.config.composition_memo).

1. ``gymnasium.make("cpsmc/CartPole-v0")``, after one make that imports and
   loads what it needs: with the memo emptied (its config composed by Hydra)
   against the same make again (remembered), eight of each, alternated.
2. ``cpsmc.config.compose.compose`` for 12 override lists of the kinds the
   Python API, the Gymnasium environments and the studies compose: each
   composed the first time (Hydra composes; the baseline, measured in this
   run) and then again (the memo's key is computed again and a copy of the
   remembered composition returned); the median of each and their ratio.
3. The memo's key alone (every file of the search path hashed, every
   ConfigStore node digested): what a composition that is not remembered
   pays for the memo.
4. A Monte Carlo's other controllers (cpsmc.app.prepare.montecarlo_controllers,
   ``montecarlo.controllers=[fosmc,sta,asta]``, the run's own asta): as a
   preflight composes them, with the memo emptied (the baseline, measured in
   this run), and as the run that follows asks for them again; eight of each,
   alternated.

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
    def make() -> float:
        return seconds(lambda: gymnasium.make("cpsmc/CartPole-v0").close())

    make()  # the env's modules imported, its kernels loaded: not part of either figure
    composed, remembered = [], []
    for _ in range(8):  # alternated: the memo emptied (Hydra composes), then the same make remembered
        module.MEMO.clear()
        composed.append(make())
        remembered.append(make())
    miss, hit = statistics.median(composed), statistics.median(remembered)
    print(f"gymnasium.make, 8 of each alternated (median ms): composed {miss * 1e3:.1f}, "
          f"remembered {hit * 1e3:.1f} -> {miss / hit:.1f}x faster")
    first = [seconds(lambda o=o: module.compose(o)) for o in OVERRIDES]
    again = [seconds(lambda o=o: module.compose(o)) for o in OVERRIDES]
    with initialize_config_dir(config_dir=str(module.CONF_DIR), version_base="1.3"):
        key = [seconds(lambda o=o: module.MEMO.key("config", o)) for o in OVERRIDES]
    miss, hit, keyed = (statistics.median(v) * 1e3 for v in (first, again, key))
    print(f"compose, {len(OVERRIDES)} override lists (median ms): composed {miss:.1f}, remembered {hit:.1f}"
          f" -> {miss / hit:.1f}x faster")
    print(f"the memo's key alone: {keyed:.1f} ms ({keyed / miss:.1%} of a composition)")
    montecarlo_controllers_ms(module)


def montecarlo_controllers_ms(module) -> None:
    """Item 4: the preflight's compositions of a Monte Carlo's other controllers against the run's."""
    from hydra import compose as hydra_compose, initialize_config_dir
    from omegaconf import OmegaConf

    from cpsmc.app.prepare import montecarlo_controllers

    overrides = ["experiment=montecarlo", "montecarlo.controllers=[fosmc,sta,asta]"]
    with initialize_config_dir(config_dir=str(module.CONF_DIR), version_base="1.3"):
        cfg = hydra_compose(config_name="config", overrides=overrides, return_hydra_config=True)
        task = OmegaConf.masked_copy(cfg, [key for key in cfg if key != "hydra"])
        composed, remembered = [], []
        for _ in range(8):
            module.MEMO.clear()
            composed.append(seconds(lambda: montecarlo_controllers(task, cfg.hydra)))
            remembered.append(seconds(lambda: montecarlo_controllers(task, cfg.hydra)))
    miss, hit = (statistics.median(v) * 1e3 for v in (composed, remembered))
    print(f"a Monte Carlo's two other controllers, 8 of each alternated (median ms): the preflight's "
          f"{miss:.1f}, the run's after it {hit:.1f} -> {miss / hit:.1f}x faster")


if __name__ == "__main__":
    main()
