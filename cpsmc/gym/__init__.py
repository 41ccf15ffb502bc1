"""Gymnasium environments on cpsmc's compiled cart-pole (``pip install cpsmc[gym]``).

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

``gymnasium.make_vec("cpsmc/CartPole-v0", num_envs=N)`` gives N lanes of the
same compiled plant, a step of every lane in one compiled pass
(:func:`cpsmc.engine.batch.step_lanes`; from 256 lanes on every core when that
measured faster at construction, or on ``num_threads``), with the reset
semantics of Gymnasium's ``SyncVectorEnv`` over the single environment,
tested step for step: ``autoreset_mode=`` NEXT_STEP (the
default), SAME_STEP or DISABLED (a keyword of ``make_vec``: Gymnasium passes a
vector entry point no ``vector_kwargs``), ``reset(seed=s)`` seeds lane i with
s + i (or give one seed per lane), ``options={"reset_mask": mask}`` resets only
those lanes, a reset's options are not repeated at automatic resets, and every
info key has its ``_key`` mask. Lane i is the single environment reset with
lane i's seed, bit for bit. The plant is the upright analytic model (``plant.model=upright``,
θ = 0 up) with the parameters, integration step and scenario of the cpsmc
config composed from ``overrides`` (the CLI's, e.g. ``["scenario=disturbance",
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

:func:`policy` turns any registered controller into a policy (a callable from
observation to action) with the environment's model, Ts and force limit.
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Mapping
from typing import Any, Optional, Sequence

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from cpsmc.common.checks import whole_number
from cpsmc.common.errors import ConfigError
from cpsmc.engine.batch import step_lanes
from cpsmc.numerics import kernels

ENV_ID = "cpsmc/CartPole-v0"

#: The reward presets (``reward=``): the weights of the per-period reward (module
#: docstring). ``centred``, the default, charges the cart's distance from the
#: track's centre as much as the pendulum's angle (q_y = 1, ∫y² in m²s against ∫θ²
#: in rad²s), so that keeping the pole up by driving to the end of the track does
#: not pay; ``angle_only`` is the earlier default (q_y = 0), kept by name.
REWARDS = {
    "centred": {"alive_bonus": 1.0, "q_y": 1.0, "r_u": 0.0, "fall_penalty": 10.0},
    "angle_only": {"alive_bonus": 1.0, "q_y": 0.0, "r_u": 0.0, "fall_penalty": 10.0},
}
#: The control period of an environment unless ``Ts=`` says otherwise (s).
DEFAULT_TS = 0.01
TASKS = ("balance", "swingup")
STATUS = np.array(["ok", "fell", "diverged", "off_track", "hit_ground", "wheel_lifted"])  # by kernels.ST_*
INFO_KEYS = (("ise", kernels.A_ISE_THETA), ("iae", kernels.A_IAE_THETA), ("ise_y", kernels.A_ISE_Y),
             ("iae_y", kernels.A_IAE_Y), ("energy", kernels.A_ENERGY))


#: The config keys an environment reads (an override of any other key would
#: be ignored, so it is refused); a policy's controller.* keys come with it.
ENV_KEYS = ("plant", "scenario", "metrics", "hal.sensors", "hal.sensor", "duration")


def env_overrides(overrides, allowed: Sequence[str] = ENV_KEYS) -> list[str]:
    """``overrides`` (one string, a list of strings, or a mapping key →
    value, as :func:`cpsmc.run` takes them) as the CLI's strings; a key the
    environment does not read is refused in one line."""
    from cpsmc.app.api import overrides_list
    from cpsmc.config.compose import override_key

    if isinstance(overrides, str):
        overrides = [overrides]
    elif not isinstance(overrides, (Mapping, Sequence)):
        raise TypeError(f"overrides: a 'key=value' string, a list of them or a mapping, got {overrides!r}")
    out = overrides_list(None, None, overrides, {})
    for text in out:
        key = override_key(text)
        group = key.replace("/", ".")
        if not any(group == a or group.startswith(a + ".") for a in allowed):
            raise ConfigError(f"{key}: cannot act in {ENV_ID} (it reads {', '.join(allowed)}; "
                              "the seed and the initial state go to reset())")
    return out


def env_config(overrides: Sequence[str] = ()) -> dict:
    """The cpsmc config of an environment: the upright model, ``overrides``
    on top (the CLI's). Refuses what cannot be batched, in one line."""
    from cpsmc.config.build import to_dict
    from cpsmc.config.compose import compose
    from cpsmc.config.explain import one_line

    try:
        cfg = to_dict(compose(["plant.model=upright", *overrides]))
    except ConfigError:
        raise
    except Exception as exc:  # Hydra's multi-line message as the CLI says it
        raise ConfigError(one_line(exc)) from None
    if cfg["plant"]["backend"] != "ode":
        raise ConfigError(f"plant.backend: the environments run the analytic plant (ode), "
                          f"got {cfg['plant']['backend']!r}")
    return cfg


class CartPoleLanes:
    """N lanes of the compiled plant with their episode clocks, metric
    integrals and status: the one implementation behind both environments."""

    def __init__(self, n: int, overrides: Sequence[str] = (), task: str = "balance",
                 sensors: bool = False, dt: float = 1e-3, Ts: float = DEFAULT_TS, force_limit: float = 30.0,
                 duration: Optional[float] = None, theta_limit: Optional[float] = None,
                 y_limit: float = 2.4, reward: str = "centred", alive_bonus: Optional[float] = None,
                 q_y: Optional[float] = None, r_u: Optional[float] = None, fall_penalty: Optional[float] = None,
                 max_episode_steps: Optional[int] = None, normalize_action: bool = False,
                 num_threads: Optional[int] = None):
        from cpsmc.config.build import build_design_model, build_scenario, build_sensor_spec
        from cpsmc.core.scenarios import schedule

        if task not in TASKS:
            raise ValueError(f"task: must be one of {list(TASKS)}, got {task!r}")
        for key, value in (("force_limit", force_limit), ("y_limit", y_limit)):
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                raise ValueError(f"{key}: must be a finite number > 0, got {value!r}")
        if reward not in REWARDS:
            raise ValueError(f"reward: must be one of {list(REWARDS)}, got {reward!r}")
        given = {"alive_bonus": alive_bonus, "q_y": q_y, "r_u": r_u, "fall_penalty": fall_penalty}
        weights = {key: REWARDS[reward][key] if value is None else value for key, value in given.items()}
        for key, value in weights.items():
            if isinstance(value, bool) or not (isinstance(value, numbers.Real) and math.isfinite(value)):
                raise ValueError(f"{key}: must be a finite number, got {value!r}")
        if not isinstance(normalize_action, (bool, np.bool_)):
            raise ValueError(f"normalize_action: must be True or False, got {normalize_action!r}")
        if not isinstance(sensors, (bool, np.bool_)):
            raise ValueError(f"sensors: must be True or False, got {sensors!r}")
        self.overrides = env_overrides(overrides)
        self.cfg = cfg = env_config(self.overrides)
        self.design = build_design_model(cfg["plant"])
        if not (isinstance(dt, (int, float)) and dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt: must be a finite number > 0 (s), got {dt!r}")
        self.dt = float(dt)
        self.Ts = float(Ts)
        n_sub = self.Ts / self.dt
        if not (n_sub >= 1 - 1e-9 and abs(n_sub - round(n_sub)) <= 1e-9 * n_sub):
            raise ValueError(f"Ts: must be a whole multiple of dt = {self.dt:g} s, got {self.Ts!r}")
        self.n_sub = int(round(n_sub))
        self.duration = float(cfg["duration"] if duration is None else duration)
        self.max_periods = int(round(self.duration / self.Ts))
        if self.max_periods < 1:
            raise ValueError(f"duration: must be at least one period Ts = {self.Ts:g} s, got {self.duration!r}")
        if max_episode_steps is not None and max_episode_steps != -1:  # -1: no step limit (Gymnasium's)
            if not whole_number(max_episode_steps, 1):
                raise ValueError(f"max_episode_steps: must be a whole number >= 1 (or -1: none), "
                                 f"got {max_episode_steps!r}")
            if int(max_episode_steps) < self.max_periods:  # (make_vec passes the registered limit)
                warnings.warn(f"{ENV_ID}: episodes end after max_episode_steps={int(max_episode_steps)} periods "
                              f"({int(max_episode_steps) * self.Ts:g} s), before duration={self.duration:g} s; "
                              f"give max_episode_steps={self.max_periods} (or -1) for the whole duration",
                              stacklevel=3)
            self.max_periods = min(self.max_periods, int(max_episode_steps))  # as TimeLimit over the env
        self.task, self.sensors = task, bool(sensors)
        self.force_limit = float(force_limit)
        limit = cfg["metrics"]["theta_limit"] if theta_limit is None else theta_limit
        self.theta_limit = math.inf if task == "swingup" else float(limit)
        self.y_limit = float(y_limit)
        self.reward = reward
        self.alive_bonus, self.q_y = float(weights["alive_bonus"]), float(weights["q_y"])
        self.r_u, self.fall_penalty = float(weights["r_u"]), float(weights["fall_penalty"])
        self.normalize_action = bool(normalize_action)
        self.settle_band = float(cfg["metrics"]["settle_band"])
        plan = schedule(build_scenario(cfg["scenario"]), self.design.params, self.dt)
        self.sched_k = np.ascontiguousarray(plan.k, dtype=np.int64)
        self.sched_P = np.ascontiguousarray(plan.packed(self.design.convention))
        self.sched_f = np.ascontiguousarray(plan.force, dtype=np.float64)
        self.spec = build_sensor_spec(cfg["hal"])
        self.g = self.design.params.g
        self.n = int(n)
        self.X = np.zeros((self.n, 4))
        self.K = np.zeros(self.n, dtype=np.int64)
        self.periods = np.zeros(self.n, dtype=np.int64)
        self.acc = np.zeros((self.n, kernels.N_ACC))
        self.status = np.zeros(self.n, dtype=np.int64)
        self.accel = np.zeros((self.n if self.sensors else 0, 2))  # (θ̈, ÿ) for the IMU
        self.U = np.zeros(self.n)
        self.num_threads = self._threads(num_threads)

    def _threads(self, num_threads: Optional[int]) -> int:
        """The numba threads a step runs the lanes on: ``num_threads`` if given
        (1 .. numba's thread count); else 1 below ``PARALLEL_LANES`` lanes or
        with one thread available (``numba.get_num_threads()``), and otherwise
        whichever of 1 and those threads stepped these lanes faster in a
        measurement here (a busy machine can make the parallel pass the
        slower one)."""
        import numba

        from cpsmc.engine.batch import PARALLEL_LANES

        most = numba.config.NUMBA_NUM_THREADS
        if num_threads is not None:
            if not whole_number(num_threads, 1, most):
                raise ValueError(f"num_threads: must be a whole number in 1..{most} (numba's threads), "
                                 f"got {num_threads!r}")
            return int(num_threads)
        allowed = numba.get_num_threads()  # numba's threads, or fewer if the caller set fewer
        if self.n < PARALLEL_LANES or allowed <= 1:
            return 1
        return min((1, allowed), key=self._time_steps)

    #: The arrays a step changes (a scratch copy of the lanes copies them).
    _STATE = ("X", "K", "U", "acc", "status", "periods", "accel")

    def _time_steps(self, threads: int, repeats: int = 3, steps: int = 10) -> float:
        """The best time (s) of ``steps`` periods of these lanes with ``threads``, on a scratch copy."""
        import copy
        import time

        scratch = copy.copy(self)
        scratch.num_threads = threads
        idle = np.zeros(self.n)
        best = math.inf
        for _ in range(repeats + 1):  # the first also loads the compiled kernel
            for name in self._STATE:
                setattr(scratch, name, getattr(self, name).copy())
            start = time.perf_counter()
            for _ in range(steps):
                scratch.step(idle)
            best = min(best, time.perf_counter() - start)
        return best

    # --- spaces ------------------------------------------------------------------------
    def observation_space(self) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float64)

    def action_space(self) -> spaces.Box:
        if self.normalize_action:  # a = u / force_limit
            return spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        return spaces.Box(-self.force_limit, self.force_limit, shape=(1,), dtype=np.float64)

    # --- episodes ------------------------------------------------------------------------
    def reset(self, mask: np.ndarray, rngs: Sequence[np.random.Generator], options: Optional[dict]) -> None:
        """Start new episodes on the lanes in ``mask`` (a boolean (N,) array),
        lane i drawing its start from its own generator ``rngs[i]``."""
        count = int(mask.sum())
        if count == 0:
            return
        options = options or {}
        if options.get("x0") is not None:
            x0 = np.asarray(options["x0"], dtype=np.float64)
            if x0.shape not in ((4,), (self.n, 4)) or not np.all(np.isfinite(x0)):
                raise ValueError(f"options.x0: must be four finite numbers [theta, dtheta, y, dy] "
                                 f"(or one row per lane), got {options['x0']!r}")
            start = np.broadcast_to(x0, (self.n, 4))[mask]
        else:
            low, high = float(options.get("low", -0.05)), float(options.get("high", 0.05))
            if not low <= high:
                raise ValueError(f"options.low: must be <= options.high, got {low!r} > {high!r}")
            start = np.array([rngs[i].uniform(low, high, size=4) for i in np.flatnonzero(mask)])
            if self.task == "swingup":
                start[:, 0] += math.pi
        self.X[mask] = start
        self.K[mask] = 0
        self.periods[mask] = 0
        self.acc[mask] = 0.0
        self.status[mask] = kernels.ST_RUNNING
        self.U[mask] = 0.0
        self._sense_accel(mask)

    def _sense_accel(self, mask: np.ndarray) -> None:
        """(θ̈, ÿ) at the reset state with no force (what the IMU reads at rest)."""
        if not self.sensors:
            return
        out = np.empty(4)
        for i in np.flatnonzero(mask):
            kernels.cartpole_derivs(self.X[i], float(self.sched_f[0]), self.sched_P[0], out)
            self.accel[i] = out[1], out[3]

    def forces(self, action, single: bool) -> np.ndarray:
        """The lanes' actions, one float64 per lane (forces in N, or u /
        force_limit with ``normalize_action``), from an action of the single
        env (shape (1,) or a number) or a vector env's batch (shape (n, 1) or
        (n,)); any other shape, or complex numbers, refused in one line."""
        a = np.asarray(action)
        allowed = ((), (1,)) if single else ((self.n, 1), (self.n,))
        what = "action" if single else "actions"
        if a.shape not in allowed or a.dtype.kind not in "biuf":
            unit = "u / force_limit" if self.normalize_action else "forces (N)"
            raise ValueError(f"{what}: expected real {unit} of shape {allowed[1] if single else allowed[0]}, "
                             f"got {a.dtype} of shape {a.shape}")
        return np.ascontiguousarray(a, dtype=np.float64).reshape(self.n)

    def step(self, a: np.ndarray, what: str = "actions") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One control period on every lane under actions ``a`` (one per lane,
        from :meth:`forces`: forces in N, or u / force_limit with
        ``normalize_action``), each clipped to ±force_limit, in one compiled
        pass (:func:`cpsmc.engine.batch.step_lanes`): (reward, terminated,
        truncated). A non-finite action is refused, nothing changed."""
        reward = np.empty(self.n)
        terminated, truncated = np.empty(self.n, dtype=bool), np.empty(self.n, dtype=bool)
        scale = self.force_limit if self.normalize_action else 1.0
        if not step_lanes(self.num_threads, self.X, self.K, a, scale, self.force_limit, self.U, self.n_sub,
                          self.dt, self.sched_k, self.sched_P, self.sched_f, self.acc, self.status, self.accel,
                          self.settle_band, self.theta_limit, self.y_limit, self.task == "swingup", self.periods,
                          self.max_periods, self.alive_bonus * self.Ts, self.q_y, self.r_u, self.fall_penalty,
                          reward, terminated, truncated):
            bad = np.flatnonzero(~np.isfinite(a))
            where = "" if self.n == 1 else f" (lanes {bad[:5].tolist()}{' ...' if len(bad) > 5 else ''})"
            raise ValueError(f"{what}: must be finite {'numbers' if self.normalize_action else 'forces (N)'}, "
                             f"got {a[bad[0]]!r}{where}")
        return reward, terminated, truncated

    def observe(self, rngs: Sequence[np.random.Generator], mask: Optional[np.ndarray] = None) -> np.ndarray:
        """The observations (N, 4) of the lanes in ``mask`` (all by default),
        lane i's sensor noise from its own generator ``rngs[i]``."""
        if not self.sensors:
            return self.X.copy() if mask is None else self.X[mask]
        rows = np.arange(self.n) if mask is None else np.flatnonzero(mask)
        s = self.spec
        step = 2 * math.pi * s.wheel_radius / s.cpr  # m per encoder count
        X, accel = self.X[rows], self.accel[rows]
        y_enc = np.floor(X[:, 2] / step) * step
        theta, dtheta = X[:, 0], X[:, 1]
        ddtheta, ddy = accel[:, 0], accel[:, 1]
        sin, cos = np.sin(theta), np.cos(theta)
        f_t = ddy * cos + s.imu_mount * ddtheta - self.g * sin
        f_u = ddy * sin - s.imu_mount * dtheta * dtheta + self.g * cos
        noise = np.array([rngs[i].standard_normal(3) for i in rows]).reshape(len(rows), 3)
        return np.stack([y_enc,
                         dtheta + s.gyro_bias + s.gyro_noise * noise[:, 0],
                         f_t + s.accel_bias + s.accel_noise * noise[:, 1],
                         f_u + s.accel_bias + s.accel_noise * noise[:, 2]], axis=1)

    def info(self) -> dict[str, np.ndarray]:
        out = {key: self.acc[:, idx].copy() for key, idx in INFO_KEYS}
        out["t"] = self.K * self.dt
        out["status"] = STATUS[self.status]
        return out


_LANE_ARGS = ("overrides", "task", "sensors", "dt", "Ts", "force_limit", "duration", "theta_limit", "y_limit",
              "reward", "alive_bonus", "q_y", "r_u", "fall_penalty", "max_episode_steps", "normalize_action",
              "num_threads")


def _lanes(n: int, kwargs: dict) -> CartPoleLanes:
    """The lanes of an environment, its keyword arguments checked by name first."""
    unknown = sorted(set(kwargs) - set(_LANE_ARGS))
    if unknown:
        raise TypeError(f"{unknown[0]}: not an argument of {ENV_ID} (one of {list(_LANE_ARGS)})")
    return CartPoleLanes(n, **kwargs)


def _render_mode(render_mode, metadata: dict):
    if render_mode is not None and render_mode not in metadata["render_modes"]:
        raise ValueError(f"render_mode: one of {[None, *metadata['render_modes']]}, got {render_mode!r}")
    return render_mode


class Frames:
    """``render_mode="rgb_array"``: the cart drawn as cpsmc's animations draw
    it (:class:`cpsmc.analysis.cartart.CartArtist`), on its track of ±y_limit,
    as (height, width, 3) uint8 frames. A figure of its own (Agg, no pyplot),
    made on the first frame."""

    SIZE_IN, DPI = (6.0, 2.5), 100  # 600 × 250 pixels

    def __init__(self, lanes: CartPoleLanes):
        self.lanes = lanes
        self._fig = None

    def _make(self) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from cpsmc.analysis.cartart import CartArtist

        lanes = self.lanes
        l = lanes.design.params.l
        self._fig = fig = Figure(figsize=self.SIZE_IN, dpi=self.DPI)
        FigureCanvasAgg(fig)
        box = (0.01, 0.12, 0.98, 0.86)
        ax = fig.add_axes(box)
        span = lanes.y_limit + 0.3
        # Metres alike both ways, the frame filled: the height the box's shape gives,
        # about the pivot (room for the pendulum up or down).
        height = 2 * span * (box[3] * self.SIZE_IN[1]) / (box[2] * self.SIZE_IN[0])
        ax.axhline(0.0, color="0.3", lw=1)
        for edge in (-lanes.y_limit, lanes.y_limit):
            ax.axvline(edge, color="0.6", lw=1, ls="--")
        ax.set_yticks([])
        self._cart = CartArtist(ax, l)
        ax.set_xlim(-span, span)
        ax.set_ylim(self._cart.pivot_h - height / 2, self._cart.pivot_h + height / 2)
        self._clock = ax.text(0.01, 0.97, "", transform=ax.transAxes, va="top", fontsize=8)

    def frame(self, lane: int) -> np.ndarray:
        if self._fig is None:
            self._make()
        lanes = self.lanes
        self._cart.draw(float(lanes.X[lane, 2]), float(lanes.X[lane, 0]))
        self._clock.set_text(f"t = {lanes.K[lane] * lanes.dt:.2f} s")
        self._fig.canvas.draw()
        return np.asarray(self._fig.canvas.buffer_rgba())[:, :, :3].copy()


class CartPoleEnv(gymnasium.Env):
    """One cart-pole (module docstring). Keyword arguments as :class:`CartPoleLanes`;
    ``render_mode``: None (no frames) or "rgb_array" (:meth:`render` draws the cart)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, render_mode: Optional[str] = None, **kwargs: Any):
        self.render_mode = _render_mode(render_mode, self.metadata)
        self.lanes = _lanes(1, kwargs)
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
        return {k: (v[0].item() if v.dtype.kind != "U" else str(v[0])) for k, v in self.lanes.info().items()}

    def render(self):
        """``render_mode="rgb_array"``: the cart now, a (250, 600, 3) uint8 frame; else None."""
        return None if self._frames is None else self._frames.frame(0)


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
        self.render_mode = _render_mode(render_mode, self.metadata)
        if not whole_number(num_envs, 1):
            raise ValueError(f"num_envs: must be an integer >= 1, got {num_envs!r}")
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode: one of {[m.value for m in AutoresetMode]}, "
                             f"got {autoreset_mode!r}") from None
        self.num_envs = n = int(num_envs)
        self.lanes = _lanes(n, kwargs)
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
        """``info`` with Gymnasium's ``_key`` mask beside every key (a copy each, as SyncVectorEnv's)."""
        info.update([("_" + k, mask.copy()) for k in tuple(info)])
        return info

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
        info = self._masked(self.lanes.info(), every)
        if self._same_step and ended.any():  # reset in this step, the episode's end in the info
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended):
                final_obs[i] = self._obs[i].copy()
            final_info = self._masked({k: v.copy() for k, v in self.lanes.info().items()}, ended)
            self.lanes.reset(ended, self._rngs, None)
            self._obs[ended] = self.lanes.observe(self._rngs, ended)
            info = self._masked(self.lanes.info(), every)
            info.update({"final_obs": final_obs, "_final_obs": ended.copy(), "final_info": final_info,
                         "_final_info": ended.copy()})
            ended = np.zeros(self.num_envs, dtype=bool)
        self._ended = ended
        return self._obs.copy(), reward, terminated, truncated, info


    def render(self):
        """``render_mode="rgb_array"``: one frame per lane, a tuple (as
        SyncVectorEnv gives); without a render mode, None."""
        return None if self._frames is None else tuple(self._frames.frame(i) for i in range(self.num_envs))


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
    cfg = env_config(overrides_list(None, None, [*lanes.overrides, f"controller={name}", *own], {}))
    design = build_design_model(cfg["plant"])
    return Policy(build_controller(cfg["controller"], design, lanes.Ts), lanes.force_limit,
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


def default_episode_steps() -> int:
    """The periods of an episode at the defaults: the config's ``duration``
    over :data:`DEFAULT_TS` (what ``spec.max_episode_steps`` says)."""
    from cpsmc.config.compose import Config

    return int(round(Config.duration / DEFAULT_TS))


def register() -> None:
    """Register ``cpsmc/CartPole-v0`` (single and vector entry points) with
    Gymnasium, with ``max_episode_steps`` the default episode's periods."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="cpsmc.gym:CartPoleEnv",
                           vector_entry_point="cpsmc.gym:CartPoleVectorEnv", disable_env_checker=False,
                           max_episode_steps=default_episode_steps())


register()
