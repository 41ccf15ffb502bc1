"""Train PPO (Stable-Baselines3) to balance cpsmc's cart-pole, and evaluate it.

PPO learns on the environment with its default reward, then is evaluated
beside ASTA (``cpsmc.policy``) and a random force on the same seeded
episodes.

    pip install -e ".[gym]" stable-baselines3     # SB3 brings torch (CPU is enough)
    python examples/train_ppo.py                  # 200,000 steps, 8 envs, 20 evaluation episodes

SB3 gets the environment through its own vector wrapper (``make_vec_env``
over ``gymnasium.make``: a ``DummyVecEnv``), which keeps each episode's
boundary exact (SB3 stores the terminal observation itself). Training uses
SB3's PPO defaults; nothing is tuned. The environment's action is its
normalised one (``normalize_action=True``: u / 30 N in [-1, 1], what PPO's
Gaussian policy assumes; ``--newtons`` gives it forces in N instead). Prints
the training wall time and, per policy, the mean return and its spread over
the episodes and how they ended (cpsmc's status: ok, fell, off_track).
"""

from __future__ import annotations

import argparse
import collections
import time

import gymnasium
import numpy as np

import cpsmc
import cpsmc.gym  # registers cpsmc/CartPole-v0


def evaluate(env, act, episodes: int, first_seed: int) -> dict:
    """Return and ending of each seeded episode of ``act`` (obs -> action) on ``env``."""
    returns, ends, times = [], [], []
    for seed in range(first_seed, first_seed + episodes):
        obs, info = env.reset(seed=seed)
        if hasattr(act, "reset"):  # a controller's own state (ASTA's gain) starts afresh too
            act.reset()
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
        ends.append(info["status"])
        times.append(info["t"])
    return {"mean": float(np.mean(returns)), "std": float(np.std(returns)),
            "ends": dict(collections.Counter(ends)), "mean_t": float(np.mean(times))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200_000, help="training env-steps (default 200000)")
    parser.add_argument("--envs", type=int, default=8, help="parallel environments (default 8)")
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="seed of training (evaluation seeds follow 1000)")
    parser.add_argument("--reward", default="centred", choices=sorted(cpsmc.gym.REWARDS),
                        help="the environment's reward preset (default: centred, the env's default)")
    parser.add_argument("--newtons", action="store_true",
                        help="actions in N (the env's default) instead of its normalised u / 30 N in [-1, 1]")
    parser.add_argument("--save", default=None, help="where to save the trained model (.zip; default: not saved)")
    args = parser.parse_args(argv)
    try:
        from stable_baselines3 import PPO
        from stable_baselines3.common.env_util import make_vec_env
    except ImportError:
        parser.error("needs Stable-Baselines3: pip install stable-baselines3")

    kwargs = {"reward": args.reward, "normalize_action": not args.newtons}
    train_env = make_vec_env(lambda: gymnasium.make(cpsmc.gym.ENV_ID, **kwargs), n_envs=args.envs, seed=args.seed)
    model = PPO("MlpPolicy", train_env, seed=args.seed, device="cpu", verbose=0)
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    wall = time.perf_counter() - start
    print(f"PPO (SB3 defaults), reward={args.reward}, normalize_action={not args.newtons}: {args.steps} steps "
          f"on {args.envs} envs in {wall:.0f} s ({args.steps / wall:.0f} steps/s)")
    if args.save:
        model.save(args.save)

    env = gymnasium.make(cpsmc.gym.ENV_ID, **kwargs)
    env.action_space.seed(args.seed)
    policies = {
        "ppo": lambda obs: model.predict(obs, deterministic=True)[0],
        "asta (cpsmc.policy)": cpsmc.policy("asta", env),  # in the env's action space (cpsmc.gym.action_map)
        "random (uniform in the action space)": lambda obs: env.action_space.sample(),
    }
    print(f"evaluation: {args.episodes} episodes, seeds 1000..{1000 + args.episodes - 1}, "
          f"at most {env.spec.max_episode_steps} steps ({env.unwrapped.lanes.duration:g} s)")
    print("| policy | mean return | std | mean episode (s) | ended |")
    print("|---|---|---|---|---|")
    for name, act in policies.items():
        r = evaluate(env, act, args.episodes, 1000)
        ends = ", ".join(f"{k} {v}" for k, v in sorted(r["ends"].items()))
        print(f"| {name} | {r['mean']:.3f} | {r['std']:.3f} | {r['mean_t']:.2f} | {ends} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
