"""The vector cpsmc environment, ``gymnasium.make_vec("cpsmc/CartPole-v0", num_envs=N)``.

N lanes of the same compiled plant (:class:`cpsmc.gym.lanes.CartPoleLanes`), a
step of every lane in one compiled pass (:func:`cpsmc.engine.batch.step_lanes`;
from 256 lanes on every core when that measured faster at construction, or on
``num_threads``). Each lane is the single environment of
:mod:`cpsmc.gym.cartpole`, whose docstring table gives the observation, action,
reward, termination and info.

The reset semantics are those of Gymnasium's ``SyncVectorEnv`` over the single
environment, tested step for step: ``autoreset_mode=`` NEXT_STEP (the default),
SAME_STEP or DISABLED (a keyword of ``make_vec``: Gymnasium passes a vector
entry point no ``vector_kwargs``), ``reset(seed=s)`` seeds lane i with s + i (or
give one seed per lane), ``options={"reset_mask": mask}`` resets only those
lanes, a reset's options are not repeated at automatic resets, and every info
key has its ``_key`` mask. Lane i is the single environment reset with lane i's
seed, bit for bit.
"""

from __future__ import annotations

import numbers
from typing import Any, Optional

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from cpsmc.common.checks import whole_number
from cpsmc.gym.lanes import ENV_ID, make_lanes
from cpsmc.gym.render import Frames, check_render_mode


class CartPoleVectorEnv(VectorEnv):
    """``num_envs`` cart-poles on the batched compiled plant, with the reset
    semantics of Gymnasium's ``SyncVectorEnv`` over the single environment
    (tested step for step): ``autoreset_mode`` NEXT_STEP (the default),
    SAME_STEP (``final_obs``/``final_info`` in the step's info) or DISABLED
    (reset ended lanes with ``options={"reset_mask": mask}``); ``seed`` an int
    (lane i seeded with seed + i) or one seed per lane, so lane i is the single
    environment reset with that seed; reset ``options`` apply to that reset
    only, not to automatic ones; every info key has its ``_key`` mask."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, render_mode: Optional[str] = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP, **kwargs: Any):
        self.render_mode = check_render_mode(render_mode, self.metadata)
        if not whole_number(num_envs, 1):
            raise ValueError(f"num_envs: must be an integer >= 1, got {num_envs!r}")
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode: one of {[m.value for m in AutoresetMode]}, "
                             f"got {autoreset_mode!r}") from None
        self.num_envs = n = int(num_envs)
        self.lanes = make_lanes(n, kwargs)
        self._frames = Frames(self.lanes) if render_mode == "rgb_array" else None
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.lanes.Ts),
                         "autoreset_mode": self.autoreset_mode}
        self.single_observation_space = self.lanes.observation_space()
        self.single_action_space = self.lanes.action_space()
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self._rngs: list[Optional[np.random.Generator]] = [None] * n  # one per lane, as SyncVectorEnv's sub-envs
        self._obs = np.zeros((n, 4))
        self._ended = np.zeros(n, dtype=bool)  # lanes whose episode ended at the last step
        self._every = np.ones(n, dtype=bool)  # every lane (never handed out: masks are copies)
        self._was_reset = np.zeros(n, dtype=bool)  # lanes reset at least once
        self._started = False
        self._next_step = self.autoreset_mode is AutoresetMode.NEXT_STEP
        self._same_step = self.autoreset_mode is AutoresetMode.SAME_STEP

    @property
    def model(self):
        """The lanes' model (as :attr:`CartPoleEnv.model`)."""
        return self.lanes.design

    def _seeds(self, seed) -> list:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, numbers.Integral) and not isinstance(seed, (bool, np.bool_)):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed: one per lane ({self.num_envs}), got {len(seeds)}")
        return seeds

    def _reset_mask(self, options: dict) -> Optional[np.ndarray]:
        mask = options.pop("reset_mask", None)
        if mask is None:
            return None
        if not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (self.num_envs,)):
            raise ValueError(f"options.reset_mask: a numpy bool array of shape ({self.num_envs},), got {mask!r}")
        if not mask.any():
            raise ValueError("options.reset_mask: at least one lane to reset, got none")
        return mask

    def _masked(self, info: dict, mask: np.ndarray) -> dict:
        """``info`` (fresh arrays, :meth:`CartPoleLanes.info`) as SyncVectorEnv
        gathers it from the lanes in ``mask``: each key beside its ``_key``
        mask; a number is 0 and a name (an object array) None on the other
        lanes. With every lane in ``mask`` the arrays are already that."""
        out = {}
        whole = bool(mask.all())
        for key, value in info.items():
            if whole:
                gathered = value
            else:
                gathered = np.zeros(self.num_envs, dtype=value.dtype) if value.dtype != object else \
                    np.full(self.num_envs, None, dtype=object)
                gathered[mask] = value[mask]
            out[key], out["_" + key] = gathered, mask.copy()
        return out

    def reset(self, *, seed=None, options: Optional[dict] = None):
        seeds = self._seeds(seed)
        options = dict(options or {})
        mask = self._reset_mask(options)
        if mask is None:
            mask = self._every
        for i in np.flatnonzero(mask):
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
        self.lanes.reset(mask, self._rngs, options or None)
        self._obs[mask] = self.lanes.observe(self._rngs, mask)
        self._ended[mask] = False
        self._was_reset |= mask
        self._started = bool(self._was_reset.all())  # every lane has an episode to step
        return self._obs.copy(), self._masked(self.lanes.info(), mask)

    def step(self, actions):
        if not self._started:
            never = np.flatnonzero(~self._was_reset).tolist()
            raise RuntimeError(f"{ENV_ID}: call reset() before step()" if len(never) == self.num_envs else
                               f"{ENV_ID}: lanes {never} were never reset: reset them before step()")
        u = self.lanes.forces(actions, single=False)
        every = self._every
        if not (self._next_step or self._same_step) and self._ended.any():  # DISABLED
            raise RuntimeError(f"{ENV_ID}: lanes {np.flatnonzero(self._ended).tolist()} ended; with "
                               "autoreset_mode DISABLED reset them first (options={'reset_mask': ...})")
        restart = self._ended if self._next_step else None
        reward, terminated, truncated = self.lanes.step(u)
        if restart is not None and restart.any():  # these lanes' step is their reset (next-step autoreset)
            self.lanes.reset(restart, self._rngs, None)
            reward[restart] = 0.0
            terminated[restart] = False
            truncated[restart] = False
        ended = terminated | truncated
        self._obs = self.lanes.observe(self._rngs)
        final = None
        if self._same_step and ended.any():  # reset in this step, the episode's end in the info
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended):
                final_obs[i] = self._obs[i].copy()
            final = {"final_obs": final_obs, "_final_obs": ended.copy(),
                     "final_info": self._masked(self.lanes.info(), ended), "_final_info": ended.copy()}
            self.lanes.reset(ended, self._rngs, None)
            self._obs[ended] = self.lanes.observe(self._rngs, ended)
            ended = np.zeros(self.num_envs, dtype=bool)
        info = self._masked(self.lanes.info(), every)  # (after a same-step reset: the new episodes')
        if final is not None:
            info.update(final)
        self._ended = ended
        return self._obs.copy(), reward, terminated, truncated, info


    def render(self):
        """``render_mode="rgb_array"``: one frame per lane, a tuple (as
        SyncVectorEnv gives); without a render mode, None."""
        return None if self._frames is None else tuple(self._frames.frame(i) for i in range(self.num_envs))
