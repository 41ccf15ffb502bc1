"""The single cpsmc cart-pole environment, ``gymnasium.make("cpsmc/CartPole-v0")``.

    >>> import gymnasium, cpsmc.gym  # importing cpsmc.gym registers the id
    >>> env = gymnasium.make("cpsmc/CartPole-v0", task="balance")
    >>> obs, info = env.reset(seed=0, options={"x0": [0.1, 0.0, 0.0, 0.0]})
    >>> policy = cpsmc.policy("asta", env)
    >>> while True:
    ...     obs, reward, terminated, truncated, info = env.step(policy(obs))
    ...     if terminated or truncated:
    ...         break
    >>> info["status"], round(info["t"], 3), f"{info['ise']:.4e}"
    ('ok', 10.0, '1.3460e-03')

The plant is the upright analytic model (``plant.model=upright``, θ = 0 up) with
the parameters, integration step and scenario of the cpsmc config composed from
``overrides`` (the CLI's, e.g. ``["scenario=disturbance",
"plant.m=0.3"]``); a scenario's events run on each episode's own clock.

=============  ===============================================================
observation    ``sensors=False``: the state [θ (rad), θ̇ (rad/s), y (m), ẏ (m/s)],
               float64. ``sensors=True``: what a real cart measures, from
               ``hal.sensor``: [y from the encoder (m, quantised to
               ``cpr`` counts per wheel turn), gyro (rad/s), accel_t, accel_u
               (m/s², the IMU's specific force along and across the rod)],
               each IMU channel with its bias and white noise from the
               environment's seeded generator (no IMU latency or sample rate).
action         [u]: force on the cart (N), in [−force_limit, force_limit]
               (default 30 N), held for one control period ``Ts`` (default
               0.01 s), a whole multiple of the integration step ``dt`` (the
               fixed-step RK4 of every cpsmc run; default 1 ms, the paper's
               runs use 0.1 ms). ``normalize_action=True``: [u / force_limit]
               in [−1, 1], float32 (what most learners assume).
reward         per period: ``alive_bonus`` · Ts − (ΔISE_θ + ``q_y`` · ΔISE_y +
               ``r_u`` · Δenergy), the period's share of the metrics of
               cpsmc's tables (trapezoidal ∫θ², ∫y², ∫u² dt; θ wrapped into
               (−π, π] in swing-up), minus ``fall_penalty`` on the period
               that terminates. ``reward="centred"`` (the default): 1 per
               second, q_y = 1, r_u = 0, 10: a cart 1 m off centre costs
               what 1 rad of angle does, so keeping the pole up by driving
               to the track's end costs the drift as well as the end.
               ``reward="angle_only"``: the earlier default, q_y = 0. A
               weight given by name beats the preset's. (What PPO learns
               under each: docs, the Gymnasium tutorial.)
terminated     balance: |θ| > ``theta_limit`` (π/2, cpsmc's "fell"); both
               tasks: |y| > ``y_limit`` (2.4 m) or a non-finite state.
truncated      after ``duration`` s (the config's, default 10 s) or
               ``max_episode_steps`` periods, whichever comes first. The id
               is registered with ``max_episode_steps`` = the default
               episode's periods (1000: 10 s at Ts = 10 ms), so
               ``gymnasium.make``'s ``TimeLimit`` and the env end an episode
               at the same step; with another ``Ts`` or ``duration`` give
               ``make`` the matching ``max_episode_steps`` (or -1: none), as
               TimeLimit counts steps, not seconds.
render         ``render_mode="rgb_array"``: ``render()`` draws the cart on its
               track (a (250, 600, 3) uint8 frame; the vector env: one per
               lane), as cpsmc's animations draw it; ``render_fps`` is one
               frame per period (1/Ts). ``"human"``: Gymnasium's make serves
               it from those frames (its HumanRendering, with pygame).
model          ``env.unwrapped.model``: the model the env integrates
               (``derivatives``, ``linearise``, ``params``; upright).
reset          balance: every state uniform in ±0.05; swing-up: θ = π + that
               (hanging down, at rest within ±0.05). ``options={"x0": [...]}``
               starts from a given state, ``options={"low": a, "high": b}``
               changes the bounds.
info           the episode so far, named as cpsmc's metrics: ``t`` (s),
               ``ise``, ``iae`` (of θ), ``ise_y``, ``iae_y``, ``energy`` (N²s),
               ``status`` (``ok``, ``fell``, ``off_track``, ``diverged``).
=============  ===============================================================

:func:`cpsmc.gym.policies.policy` (``cpsmc.policy``) turns any registered controller into a
policy (a callable from observation to action) with the environment's model, Ts and force
limit. The vector environment (:mod:`cpsmc.gym.vector`) steps N such lanes at once.
"""

from __future__ import annotations

from typing import Any, Optional

import gymnasium
import numpy as np

from cpsmc.gym.lanes import ENV_ID, make_lanes
from cpsmc.gym.render import Frames, check_render_mode


class CartPoleEnv(gymnasium.Env):
    """One cart-pole (module docstring). Keyword arguments as :class:`cpsmc.gym.lanes.CartPoleLanes`;
    ``render_mode``: None (no frames) or "rgb_array" (:meth:`render` draws the cart)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, render_mode: Optional[str] = None, **kwargs: Any):
        self.render_mode = check_render_mode(render_mode, self.metadata)
        self.lanes = make_lanes(1, kwargs)
        self._frames = Frames(self.lanes) if render_mode == "rgb_array" else None
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.lanes.Ts)}  # one frame per period
        self.observation_space = self.lanes.observation_space()
        self.action_space = self.lanes.action_space()
        self._done = True

    @property
    def model(self):
        """The environment's model (:class:`cpsmc.core.model.CartPoleModel`, the
        upright convention): ``derivatives(x, force)``, ``linearise()`` → (A, B)
        about the upright equilibrium, ``params`` (m, M, l, g, SI), as cpsmc's
        controllers use it."""
        return self.lanes.design

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        self.lanes.reset(np.ones(1, dtype=bool), [self.np_random], options)
        self._done = False
        return self.lanes.observe([self.np_random])[0], self._info()

    def step(self, action):
        if self._done:
            raise RuntimeError(f"{ENV_ID}: call reset() before step() (and after an episode ends)")
        reward, terminated, truncated = self.lanes.step(self.lanes.forces(action, single=True), "action")
        self._done = bool(terminated[0] or truncated[0])
        return (self.lanes.observe([self.np_random])[0], float(reward[0]), bool(terminated[0]),
                bool(truncated[0]), self._info())

    def _info(self) -> dict:
        return {k: (v[0] if v.dtype == object else v[0].item()) for k, v in self.lanes.info().items()}

    def render(self):
        """``render_mode="rgb_array"``: the cart now, a (250, 600, 3) uint8 frame; else None."""
        return None if self._frames is None else self._frames.frame(0)
