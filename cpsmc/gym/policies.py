"""Any registered cpsmc controller as a policy on a cpsmc environment
(:func:`policy`, also ``cpsmc.policy``): the environment's model, Ts and force
limit, its actions in the (wrapped) environment's action space."""

from __future__ import annotations

from typing import Optional, Sequence

import gymnasium
import numpy as np

from cpsmc.common.errors import ConfigError
from cpsmc.gym.lanes import ENV_ID, ENV_KEYS, CartPoleLanes, env_config, env_overrides


class Policy:
    """A cpsmc controller as a policy: ``policy(obs) -> action`` for one
    environment (obs (4,)) or a vector one (obs (N, 4), one controller state
    per lane). ``reset()`` (all lanes, or a boolean mask) restarts the
    controllers' own state, e.g. ASTA's adaptive gain, for new episodes."""

    def __init__(self, controller, force_limit: float, to_action=None):
        self.controller = controller
        self.limit = min(float(controller.u_limit), float(force_limit))
        self._to_action = to_action  # forces (N) -> the (wrapped) env's actions (:func:`action_map`)
        self._first = np.array(controller.first_state(controller.config_gains), dtype=np.float64)
        self._states: Optional[np.ndarray] = None

    def __call__(self, obs) -> np.ndarray:
        x = np.asarray(obs)
        if x.ndim not in (1, 2) or x.shape[-1] != 4 or x.dtype.kind not in "biuf":
            raise ValueError(f"obs: expected the state [θ, θ̇, y, ẏ] (shape (4,), or (n, 4) for a vector env), "
                             f"got {x.dtype} of shape {x.shape}")
        x = x.astype(np.float64)
        if not np.all(np.isfinite(x)):
            raise ValueError("obs: not finite (NaN or inf): no action for an unknown state")
        out = self._forces(x)
        return out if self._to_action is None else self._to_action(out)

    def _forces(self, x: np.ndarray) -> np.ndarray:
        """The controllers' forces (N) for states ``x`` ((4,) or (n, 4))."""
        ctrl = self.controller
        if x.ndim == 1:
            return np.array([np.clip(ctrl.update(x), -self.limit, self.limit)])
        if self._states is None or len(self._states) != len(x):
            self._states = np.tile(self._first, (len(x), 1))
        out = np.empty((len(x), 1))
        own = ctrl.state
        try:
            for i in range(len(x)):
                ctrl.state = self._states[i]  # a view: the lane's state is advanced in place
                out[i, 0] = ctrl.update(x[i])
        finally:
            ctrl.state = own
        np.clip(out, -self.limit, self.limit, out=out)
        return out

    def reset(self, mask: Optional[np.ndarray] = None) -> None:
        self.controller.reset()
        if self._states is not None:
            rows = slice(None) if mask is None else np.asarray(mask, dtype=bool)
            self._states[rows] = self._first


#: Wrappers (single or vector, by Gymnasium's class name) that change neither
#: what a controller sees nor what it does nor how often: cpsmc.policy passes
#: through them.
TRANSPARENT_WRAPPERS = ("TimeLimit", "OrderEnforcing", "PassiveEnvChecker", "RecordEpisodeStatistics",
                        "RecordVideo", "RenderCollection", "HumanRendering", "NormalizeReward", "TransformReward",
                        "ClipReward", "DictInfoToList")


def _transparent_wrappers() -> tuple:
    """The classes of :data:`TRANSPARENT_WRAPPERS` this Gymnasium has (single and vector)."""
    from gymnasium import wrappers
    from gymnasium.wrappers import vector as vector_wrappers

    return tuple(cls for module in (wrappers, vector_wrappers) for name in TRANSPARENT_WRAPPERS
                 if isinstance(cls := getattr(module, name, None), type))


def policy(name: str, env, overrides: Sequence[str] = ()) -> Policy:
    """Controller ``name`` (any registered law, its configured gains and
    surface on the upright model; ``overrides`` as the CLI's, e.g.
    ``["controller.k1=5"]``) as a policy on ``env`` (a cpsmc environment, as
    made, wrapped or vectorised): its model, Ts and force limit."""
    from cpsmc.config.build import build_controller, build_design_model

    lanes = getattr(getattr(env, "unwrapped", env), "lanes", None)
    if not isinstance(lanes, CartPoleLanes):
        raise ValueError(f"env: a cpsmc environment ({ENV_ID}), got {type(env).__name__}")
    if lanes.sensors:
        raise ValueError("env: a controller needs the state as its observation (make the env with sensors=False)")
    from cpsmc.app.api import overrides_list
    from cpsmc.config.compose import override_key

    own = env_overrides(overrides, allowed=(*ENV_KEYS, "controller"))
    if any(override_key(o) == "controller" for o in own):
        raise ConfigError(f"controller: the policy's law is its name, {name!r}; overrides set controller.* keys")
    if any(override_key(o) == "controller.Ts" for o in own):  # (it would be ignored)
        raise ConfigError(f"controller.Ts: the policy acts once per step of the env, every {lanes.Ts:g} s "
                          "(make the env with Ts=... to change it)")
    config = env_config(overrides_list(None, None, [*lanes.overrides, f"controller={name}", *own], {}))
    design = build_design_model(config.plant)
    return Policy(build_controller(config.controller, design, lanes.Ts), lanes.force_limit,
                  action_map(env, lanes))


def action_map(env, lanes: CartPoleLanes):
    """forces (N) → the actions ``env`` takes, through its wrappers: the
    environment's own ``normalize_action`` (u / force_limit), then each
    ``RescaleAction`` inverted (single or vector), ``ClipAction`` as it is (a
    policy's forces are within the limits). Past those, only wrappers that
    change neither the observation nor the action nor the period
    (:data:`TRANSPARENT_WRAPPERS`: time limits, checkers, statistics, video,
    rewards) are allowed; any other is refused in one line, naming it. None
    when nothing is to be mapped."""
    from gymnasium.vector import VectorWrapper
    from gymnasium.wrappers import ClipAction, RescaleAction
    from gymnasium.wrappers import vector as vector_wrappers

    rescales, chain, e = [], [], env
    while isinstance(e, (gymnasium.Wrapper, VectorWrapper)):
        chain.append(e)
        e = e.env
    passing = (ClipAction, vector_wrappers.ClipAction, *_transparent_wrappers())
    for wrapper in reversed(chain):  # innermost first: the order the inverses apply in
        if isinstance(wrapper, (RescaleAction, vector_wrappers.RescaleAction)):
            rescales.append(_rescale_bounds(wrapper, VectorWrapper))
        elif not isinstance(wrapper, passing):
            raise ValueError(f"env: cpsmc.policy cannot act through {type(wrapper).__name__} (a controller needs "
                             "the state, its own period and forces; it undoes RescaleAction and ClipAction and "
                             "passes through time limits, checkers, statistics, video and reward wrappers)")
    if not rescales and not lanes.normalize_action:
        return None

    dtype = (env.single_action_space if hasattr(env, "single_action_space") else env.action_space).dtype

    def to_action(u: np.ndarray) -> np.ndarray:
        a = u / lanes.force_limit if lanes.normalize_action else u
        for low, high, f_low, f_high in rescales:
            a = low + (a - f_low) * (high - low) / (f_high - f_low)
        return a.astype(dtype)

    return to_action


def _rescale_bounds(wrapper, vector_wrapper_type) -> tuple:
    """(low, high, f(low), f(high)) of a RescaleAction wrapper f (single or
    vector): f is affine, so these invert it."""
    batch = isinstance(wrapper, vector_wrapper_type)
    space = wrapper.single_action_space if batch else wrapper.action_space
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    if batch:
        f_low, f_high = (np.asarray(wrapper.actions(np.tile(b, (wrapper.num_envs, 1))))[0] for b in (low, high))
    else:
        f_low, f_high = (np.asarray(wrapper.action(b), dtype=np.float64) for b in (low, high))
    return low, high, f_low, f_high
