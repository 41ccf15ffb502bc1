"""Gymnasium environments on cpsmc's compiled cart-pole (``pip install cpsmc[gym]``;
importing this package registers ``cpsmc/CartPole-v0``): the single environment
(``cpsmc.gym.cartpole``, whose docstring table gives the observation, action, reward,
termination and reset), the vector one with ``SyncVectorEnv``'s reset semantics
(``cpsmc.gym.vector``), the lanes both step in one compiled pass (``cpsmc.gym.lanes``),
their ``rgb_array`` frames (``cpsmc.gym.render``) and any cpsmc controller as a policy
(``cpsmc.gym.policies``).
"""

from __future__ import annotations

import gymnasium

from cpsmc.gym.cartpole import CartPoleEnv
from cpsmc.gym.lanes import DEFAULT_TS, ENV_ID, ENV_KEYS, REWARDS, TASKS, CartPoleLanes, default_episode_steps, \
    env_config, env_overrides
from cpsmc.gym.policies import TRANSPARENT_WRAPPERS, Policy, action_map, policy
from cpsmc.gym.vector import CartPoleVectorEnv

__all__ = ["ENV_ID", "CartPoleEnv", "CartPoleVectorEnv", "CartPoleLanes", "Policy", "policy", "action_map",
           "env_config", "env_overrides", "default_episode_steps", "register", "REWARDS", "DEFAULT_TS", "TASKS",
           "ENV_KEYS", "TRANSPARENT_WRAPPERS"]


def register() -> None:
    """Register ``cpsmc/CartPole-v0`` (single and vector entry points) with
    Gymnasium, with ``max_episode_steps`` the default episode's periods."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="cpsmc.gym:CartPoleEnv",
                           vector_entry_point="cpsmc.gym:CartPoleVectorEnv", disable_env_checker=False,
                           max_episode_steps=default_episode_steps())


register()
