"""The lanes behind both cpsmc environments: N copies of the compiled
analytic cart-pole with their episode clocks, metric integrals, rewards and
status, stepped in one compiled pass (:func:`cpsmc.engine.batch.step_lanes`).

:class:`CartPoleLanes` is the one implementation the single environment
(:mod:`cpsmc.gym.cartpole`, one lane) and the vector environment
(:mod:`cpsmc.gym.vector`, N lanes) share, so lane i of the vector env is the
single env with lane i's seed, bit for bit. Its config is cpsmc's, composed
from the CLI's overrides (:func:`env_config`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Optional, Sequence

import numpy as np
from gymnasium import spaces

from cpsmc.common.checks import finite_number, whole_number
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
#: The status names by kernels.ST_*, as Python strings (an object array: what
#: SyncVectorEnv gathers a name into, so a vector env's info needs no conversion).
STATUS = np.array(["ok", "fell", "diverged", "off_track", "hit_ground", "wheel_lifted"], dtype=object)
INFO_KEYS = (("ise", kernels.A_ISE_THETA), ("iae", kernels.A_IAE_THETA), ("ise_y", kernels.A_ISE_Y),
             ("iae_y", kernels.A_IAE_Y), ("energy", kernels.A_ENERGY))
_INFO_NAMES = tuple(key for key, _ in INFO_KEYS)
_INFO_COLUMNS = np.array([idx for _, idx in INFO_KEYS])


#: The config keys an environment reads (an override of any other key would
#: be ignored, so it is refused); a policy's controller.* keys come with it.
ENV_KEYS = ("plant", "scenario", "metrics", "hal.sensors", "hal.sensor", "duration")


#: What a reset's ``options`` may hold (the vector env takes its ``reset_mask`` first).
RESET_OPTIONS = ("x0", "low", "high")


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


def env_config(overrides: Sequence[str] = ()):
    """The typed cpsmc config (:class:`cpsmc.config.compose.Config`) of an
    environment: the upright model, ``overrides`` on top (the CLI's).
    Refuses what cannot be batched, in one line."""
    from cpsmc.config.compose import compose
    from cpsmc.config.explain import one_line
    from cpsmc.config.typed import typed_config

    try:
        config = typed_config(compose(["plant.model=upright", *overrides]))
    except ConfigError:
        raise
    except Exception as exc:  # Hydra's multi-line message as the CLI says it
        raise ConfigError(one_line(exc)) from None
    if config.plant.backend != "ode":
        raise ConfigError(f"plant.backend: the environments run the analytic plant (ode), "
                          f"got {config.plant.backend!r}")
    return config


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
            if not (finite_number(value) and value > 0):
                raise ValueError(f"{key}: must be a finite number > 0, got {value!r}")
        if reward not in REWARDS:
            raise ValueError(f"reward: must be one of {list(REWARDS)}, got {reward!r}")
        given = {"alive_bonus": alive_bonus, "q_y": q_y, "r_u": r_u, "fall_penalty": fall_penalty}
        weights = {key: REWARDS[reward][key] if value is None else value for key, value in given.items()}
        for key, value in weights.items():
            if not finite_number(value):
                raise ValueError(f"{key}: must be a finite number, got {value!r}")
        if not isinstance(normalize_action, (bool, np.bool_)):
            raise ValueError(f"normalize_action: must be True or False, got {normalize_action!r}")
        if not isinstance(sensors, (bool, np.bool_)):
            raise ValueError(f"sensors: must be True or False, got {sensors!r}")
        self.overrides = env_overrides(overrides)
        self.config = config = env_config(self.overrides)
        self.design = build_design_model(config.plant)
        if not (finite_number(dt) and dt > 0):
            raise ValueError(f"dt: must be a finite number > 0 (s), got {dt!r}")
        self.dt = float(dt)
        self.Ts = float(Ts)
        n_sub = self.Ts / self.dt
        if not (n_sub >= 1 - 1e-9 and abs(n_sub - round(n_sub)) <= 1e-9 * n_sub):
            raise ValueError(f"Ts: must be a whole multiple of dt = {self.dt:g} s, got {self.Ts!r}")
        self.n_sub = int(round(n_sub))
        self.duration = float(config.duration if duration is None else duration)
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
        limit = config.metrics.theta_limit if theta_limit is None else theta_limit
        if task != "swingup" and not (finite_number(limit) and limit > 0):
            raise ValueError(f"theta_limit: must be a finite number > 0 (rad), got {limit!r}")
        self.theta_limit = math.inf if task == "swingup" else float(limit)
        self.y_limit = float(y_limit)
        self.reward = reward
        self.alive_bonus, self.q_y = float(weights["alive_bonus"]), float(weights["q_y"])
        self.r_u, self.fall_penalty = float(weights["r_u"]), float(weights["fall_penalty"])
        self.normalize_action = bool(normalize_action)
        self.settle_band = float(config.metrics.settle_band)
        plan = schedule(build_scenario(config.scenario), self.design.params, self.dt)
        self.sched_k = np.ascontiguousarray(plan.k, dtype=np.int64)
        self.sched_P = np.ascontiguousarray(plan.packed(self.design.convention))
        self.sched_f = np.ascontiguousarray(plan.force, dtype=np.float64)
        self.spec = build_sensor_spec(config.hal)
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
        for key in options:
            if key not in RESET_OPTIONS:
                raise ValueError(f"options.{key}: not a reset option of {ENV_ID} (it reads "
                                 f"{', '.join(RESET_OPTIONS)})")
        if options.get("x0") is not None:
            try:
                x0 = np.asarray(options["x0"], dtype=np.float64)
            except (TypeError, ValueError):
                x0 = np.full(0, np.nan)  # (refused just below, in the same words)
            if x0.shape not in ((4,), (self.n, 4)) or not np.all(np.isfinite(x0)):
                raise ValueError(f"options.x0: must be four finite numbers [theta, dtheta, y, dy] "
                                 f"(or one row per lane), got {options['x0']!r}")
            start = np.broadcast_to(x0, (self.n, 4))[mask]
        else:
            low, high = options.get("low", -0.05), options.get("high", 0.05)
            for key, value in (("low", low), ("high", high)):
                if not finite_number(value):
                    raise ValueError(f"options.{key}: must be a finite number (rad, rad/s, m, m/s), got {value!r}")
            low, high = float(low), float(high)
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
        """Fresh arrays, one per key (``INFO_KEYS``, then ``t`` and ``status``);
        the metrics' are the rows of one fresh (keys, N) block, none of them the
        lanes' own state."""
        columns = self.acc.take(_INFO_COLUMNS, axis=1).T.copy()  # one (keys, N) copy, a row per key
        out = dict(zip(_INFO_NAMES, columns))
        out["t"] = self.K * self.dt
        out["status"] = STATUS[self.status]
        return out


_LANE_ARGS = ("overrides", "task", "sensors", "dt", "Ts", "force_limit", "duration", "theta_limit", "y_limit",
              "reward", "alive_bonus", "q_y", "r_u", "fall_penalty", "max_episode_steps", "normalize_action",
              "num_threads")


def make_lanes(n: int, kwargs: dict) -> CartPoleLanes:
    """The lanes of an environment, its keyword arguments checked by name first."""
    unknown = sorted(set(kwargs) - set(_LANE_ARGS))
    if unknown:
        raise TypeError(f"{unknown[0]}: not an argument of {ENV_ID} (one of {list(_LANE_ARGS)})")
    return CartPoleLanes(n, **kwargs)


def default_episode_steps() -> int:
    """The periods of an episode at the defaults: the config's ``duration``
    over :data:`DEFAULT_TS` (what ``spec.max_episode_steps`` says)."""
    from cpsmc.config.compose import Config

    return int(round(Config.duration / DEFAULT_TS))
