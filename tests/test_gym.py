"""The Gymnasium environments (cpsmc.gym): Gymnasium's own checker, seeding,
batched ≡ single, controllers as policies reproducing cpsmc's own runs."""

import math
import warnings

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

gymnasium = pytest.importorskip("gymnasium")

from cpsmc.common.errors import ConfigError  # noqa: E402
from cpsmc.gym import ENV_ID  # noqa: E402
import cpsmc  # noqa: E402
import cpsmc.gym  # noqa: E402  (registers cpsmc/CartPole-v0)


def make(**kw):
    return gymnasium.make("cpsmc/CartPole-v0", **kw)


@pytest.mark.parametrize("kw", [{}, {"task": "swingup"}, {"sensors": True},
                                {"overrides": ["scenario=disturbance"]}])
def test_check_env_passes(kw):
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        # The checker recommends a [-1, 1] action and bounded observations; a
        # force in N and a state with no bounds are what this environment is.
        warnings.filterwarnings("ignore", message=".*(symmetric and normalized|infinity).*")
        check_env(make(**kw).unwrapped)


def test_seeded_resets_are_reproducible():
    def episode(seed):
        env = make(sensors=True)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(5)
        for _ in range(50):
            obs, *_ = env.step(rng.uniform(-5, 5, 1))
            out.append(obs)
        return np.array(out)

    assert_array_equal(episode(3), episode(3))
    assert not np.array_equal(episode(3), episode(4))


def single_episode(x0, actions, **kw):
    env = make(**kw)
    obs, _ = env.reset(seed=0, options={"x0": x0})
    rows = []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        rows.append((obs, r, term, trunc, info["ise"]))
        if term or trunc:
            break
    return rows


@pytest.mark.parametrize("n", [5, 300])  # 300: the lanes run on every core (prange)
def test_vector_lane_equals_single_env(n):
    rng = np.random.default_rng(1)
    x0 = rng.uniform(-0.2, 0.2, (n, 4))
    actions = rng.uniform(-30, 30, (120, n, 1))
    envs = gymnasium.make_vec("cpsmc/CartPole-v0", num_envs=n, overrides=["scenario=uncertainty"],
                              duration=1.0)
    envs.reset(seed=0, options={"x0": x0})
    steps = [envs.step(a) for a in actions]
    for lane in (0, n // 2, n - 1):
        single = single_episode(x0[lane], actions[:, lane], overrides=["scenario=uncertainty"], duration=1.0)
        assert len(single) <= len(steps)
        for k, (obs, r, term, trunc, ise) in enumerate(single):
            v_obs, v_r, v_term, v_trunc, v_info = steps[k]
            assert_array_equal(v_obs[lane], obs)
            assert v_r[lane] == r and v_term[lane] == term and v_trunc[lane] == trunc
            assert v_info["ise"][lane] == ise
        # Some lanes fall before 1 s under random forces, others are cut at 1 s: both ends tested.
    ends = [s[2] | s[3] for s in steps]
    assert np.any(ends)


@pytest.mark.parametrize("controller,scenario", [("asta", "nominal"), ("sta", "uncertainty"),
                                                 ("fosmc", "disturbance")])
def test_policy_episode_reproduces_a_cpsmc_run(controller, scenario):
    """A controller as a policy on the environment is a cpsmc run: the
    episode's metrics are the run's, to the last bit of the same arithmetic."""
    env = make(overrides=[f"scenario={scenario}"])
    obs, info = env.reset(seed=0, options={"x0": [0.1, 0.0, 0.0, 0.0]})
    policy = cpsmc.policy(controller, env)
    total = 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        total += reward
        if terminated or truncated:
            break
    run = cpsmc.run(controller, scenario, overrides=["plant.model=upright", "controller.u_limit=30",
                                                     "plant.dt=0.001", "controller.Ts=0.01"])
    assert info["status"] == run.metrics["status"] == "ok"
    for key in ("ise", "iae", "energy", "ise_y"):
        assert_allclose(info[key], run.metrics[key], rtol=1e-12, err_msg=key)
    assert_allclose(info["t"], 10.0)
    # reward (the default, centred): 1 per second alive minus the ISE of θ and of y
    assert_allclose(total, 10.0 - info["ise"] - info["ise_y"], rtol=1e-9)


def test_vector_policy_keeps_one_controller_state_per_lane():
    x0 = np.array([[0.1, 0, 0, 0], [-0.05, 0.2, 0, 0], [0.02, 0, 0.1, 0]])
    envs = gymnasium.make_vec("cpsmc/CartPole-v0", num_envs=3, duration=2.0)
    obs, _ = envs.reset(seed=0, options={"x0": x0})
    policy = cpsmc.policy("asta", envs)
    for _ in range(200):
        obs, r, term, trunc, info = envs.step(policy(obs))
    for lane in range(3):
        env = make(duration=2.0)
        o, _ = env.reset(seed=0, options={"x0": x0[lane]})
        single = cpsmc.policy("asta", env)
        for _ in range(200):
            o, _, _, _, i = env.step(single(o))
        assert i["ise"] == info["ise"][lane]


def test_swingup_starts_hanging_and_wraps_the_angle():
    env = make(task="swingup", duration=3.0, y_limit=50.0)
    obs, _ = env.reset(seed=2)
    assert abs(abs(obs[0]) - math.pi) < 0.06
    # Pump energy in (bang-bang on θ̇ cos θ, against its sign: dE/dt = -m l cos θ θ̇ ÿ): the pole swings up and over.
    thetas = []
    for _ in range(300):
        obs, r, term, trunc, info = env.step(np.array([-20.0 * math.copysign(1.0, obs[1] * math.cos(obs[0]) or 1.0)]))
        thetas.append(obs[0])
        if term or trunc:
            break
    thetas = np.array(thetas)
    assert np.all(np.abs(thetas) <= math.pi)
    assert np.min(np.abs(thetas)) < 1.0, "the bang-bang pump never brought the pole near the top"
    assert not term, "swing-up has no angle termination"


def test_falling_terminates_with_the_penalty():
    env = make(fall_penalty=10.0)
    env.reset(seed=0, options={"x0": [1.0, 0.0, 0.0, 0.0]})
    for _ in range(1000):
        obs, r, term, trunc, info = env.step(np.zeros(1))
        if term:
            break
    assert term and info["status"] == "fell" and abs(obs[0]) > math.pi / 2
    assert r < -9.0


def test_sensor_observation_is_what_a_cart_measures():
    env = make(sensors=True, overrides=["hal.sensor.gyro_noise=0", "hal.sensor.accel_noise=0"])
    obs, _ = env.reset(seed=0, options={"x0": [0.0, 0.0, 0.0123, 0.0]})
    spec = env.unwrapped.lanes.spec
    step = 2 * math.pi * spec.wheel_radius / spec.cpr
    assert_allclose(obs[0] / step, round(obs[0] / step), atol=1e-9)  # whole encoder counts
    assert abs(obs[0] - 0.0123) <= step
    assert_allclose(obs[1], spec.gyro_bias, atol=1e-12)                # at rest: only the bias
    assert_allclose(obs[3], 9.8 + spec.accel_bias, atol=1e-12)         # upright at rest: g along the rod


@pytest.mark.parametrize("kw,message", [
    ({"task": "cartwheel"}, "task: must be one of"),
    ({"Ts": 0.0015}, "Ts: must be a whole multiple of dt"),
    ({"force_limit": math.inf}, "force_limit: must be a finite number"),
    ({"gains": 1}, "gains: not an argument"),
])
def test_bad_arguments_fail_in_one_line(kw, message):
    with pytest.raises((ValueError, TypeError), match=message):
        make(**kw)


def test_the_rigid_body_plant_is_refused():
    with pytest.raises(ConfigError, match="plant.backend: the environments run the analytic plant"):
        make(overrides=["plant=pymunk"])


def test_policy_refuses_a_sensor_observation():
    with pytest.raises(ValueError, match="needs the state"):
        cpsmc.policy("asta", make(sensors=True))


def test_the_id_resolves_without_importing_cpsmc_gym_first():
    import subprocess
    import sys

    code = ("import gymnasium; env = gymnasium.make('cpsmc.gym:cpsmc/CartPole-v0'); "
            "print(env.reset(seed=0)[0].shape)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "(4,)", out.stderr


def test_inputs_an_environment_cannot_use_are_refused_in_one_line():
    env = gymnasium.make(ENV_ID)
    env.reset(seed=0)
    for bad in ([1.0, 2.0], [[1.0]], np.array([1 + 2j])):
        with pytest.raises(ValueError, match=r"^action: expected real forces \(N\) of shape \(1,\)"):
            env.step(bad)
    env.step(np.array([1.0]))
    env.step(0.5)  # a number is the one force
    venv = gymnasium.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"^actions: expected real forces \(N\) of shape \(4, 1\), got float64 of "
                                         r"shape \(4, 2\)"):
        venv.step(np.zeros((4, 2)))
    venv.step(np.zeros(4))
    # Overrides: a string, a list or a mapping; a key the environment does not read is refused.
    for overrides in ("scenario=disturbance", ["scenario=disturbance"], {"scenario": "disturbance"}):
        assert gymnasium.make(ENV_ID, overrides=overrides).unwrapped.lanes.overrides == ["scenario=disturbance"]
    assert gymnasium.make(ENV_ID, overrides=["duration=2"]).unwrapped.lanes.duration == 2.0
    for key in ("hal=can", "live=true", "controller.Ts=0.1", "seed=3"):
        with pytest.raises(ConfigError, match=rf"^{key.split('=')[0]}: cannot act in {ENV_ID}"):
            gymnasium.make(ENV_ID, overrides=[key])
    with pytest.raises(ValueError, match=r"^sensors: must be True or False, got 'yes'"):
        gymnasium.make(ENV_ID, sensors="yes")
    for limit in (-1.0, math.nan):  # every episode would end at once, or never
        with pytest.raises(ValueError, match=r"^theta_limit: must be a finite number > 0 \(rad\)"):
            gymnasium.make(ENV_ID, theta_limit=limit)
    for options, said in (({"x0s": [0.1, 0, 0, 0]}, r"^options\.x0s: not a reset option of"),
                          ({"low": math.nan}, r"^options\.low: must be a finite number"),
                          ({"high": [1, 2]}, r"^options\.high: must be a finite number"),
                          ({"x0": "abc"}, r"^options\.x0: must be four finite numbers")):
        with pytest.raises(ValueError, match=said):
            env.reset(seed=0, options=options)
    with pytest.raises(ConfigError, match=r"^controller: no option 'nope' \(available: "):
        cpsmc.policy("nope", env)
    with pytest.raises(ConfigError, match=r"^controller: the policy's law is its name, 'asta'"):
        cpsmc.policy("asta", env, overrides=["controller=sta"])
    with pytest.raises(ConfigError, match=r"^controller\.Ts: the policy acts once per step of the env, every 0\.01 s"):
        cpsmc.policy("asta", env, overrides=["controller.Ts=0.001"])
    act = cpsmc.policy("asta", env)
    with pytest.raises(ValueError, match=r"^obs: expected the state"):
        act([0.1, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"^obs: not finite"):
        act([np.nan, 0.0, 0.0, 0.0])


@pytest.mark.filterwarnings("ignore:.*render_mode='human':UserWarning")  # Gymnasium's own, before our refusal
def test_render_mode_none_is_accepted_and_the_model_is_the_env_s_own():
    """gymnasium.make(..., render_mode=None) works (scripts and wrappers pass it); another
    mode is refused in one line; ``env.unwrapped.model`` is the model the env integrates."""
    env = gymnasium.make(ENV_ID, render_mode=None, Ts=0.02)
    assert env.unwrapped.render_mode is None and env.metadata["render_fps"] == 50
    # ("human" Gymnasium's make serves from rgb_array frames, with its HumanRendering wrapper.)
    with pytest.raises(ValueError, match=r"^render_mode: one of \[None, 'rgb_array'\], got 'ansi'"), \
            warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Gymnasium's own warning of the same, before the env refuses it
        gymnasium.make(ENV_ID, render_mode="ansi")
    model = env.unwrapped.model
    A, B = model.linearise()
    assert A.shape == (4, 4) and B.shape in ((4,), (4, 1))
    assert model.convention == "upright" and model.params.m > 0
    env.reset(seed=0, options={"x0": [0.1, 0.0, 0.0, 0.0]})
    x = np.array([0.1, 0.0, 0.0, 0.0])
    assert np.allclose(model.derivatives(x, 0.0)[1], A[1] @ x, rtol=0.05)  # the linearisation of its own model
    venv = gymnasium.make_vec(ENV_ID, num_envs=2, render_mode=None)
    assert venv.unwrapped.model.params == model.params and venv.metadata["render_fps"] == 100


def _same_infos(ours: dict, theirs: dict) -> None:
    """Gymnasium's vector infos: the same keys and ``_key`` masks, and the same
    values and dtypes on every lane (those outside a mask too: 0, or None)."""
    assert set(ours) == set(theirs), (sorted(ours), sorted(theirs))
    for key, value in theirs.items():
        if isinstance(value, dict):
            _same_infos(ours[key], value)
        elif key == "final_obs":  # (an object array of per-lane arrays, None elsewhere)
            assert ours[key].dtype == value.dtype and len(ours[key]) == len(value), key
            for a, b in zip(ours[key], value):
                assert (a is None and b is None) or np.array_equal(a, b), (key, a, b)
        else:
            assert ours[key].dtype == value.dtype, (key, ours[key].dtype, value.dtype)
            assert_array_equal(ours[key], value, err_msg=key)


@pytest.mark.parametrize("mode", ["NextStep", "SameStep", "Disabled"])
@pytest.mark.parametrize("sensors", [False, True])
def test_the_vector_env_is_sync_vector_env_over_the_single_env_step_for_step(mode, sensors):
    """gymnasium.make_vec's vector entry point against SyncVectorEnv over
    gymnasium.make: observations, rewards, ends and infos equal at every step,
    episodes ending by falls and by the time limit, in each autoreset mode;
    seeds per lane, a reset's options that automatic resets do not repeat, and
    a partial reset (reset_mask) on the way."""
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    n, kw = 4, {"duration": 0.4, "sensors": sensors}
    autoreset = AutoresetMode(mode)
    # A vector entry point takes its arguments as keywords (Gymnasium refuses
    # vector_kwargs for one; those are SyncVectorEnv's, as below).
    ours = gymnasium.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                              autoreset_mode=autoreset, **kw)
    theirs = SyncVectorEnv([lambda: make(**kw) for _ in range(n)], autoreset_mode=autoreset)
    assert ours.metadata["autoreset_mode"] == autoreset
    rng = np.random.default_rng(3)
    options = {"low": -0.3, "high": 0.3}  # the first reset only: automatic resets use the defaults

    def both(call):
        a, b = call(ours), call(theirs)
        assert_array_equal(a[0], b[0])
        for x, y in zip(a[1:-1], b[1:-1]):
            assert_array_equal(x, y)
        _same_infos(a[-1], b[-1])
        return b

    both(lambda e: e.reset(seed=[11, 5, 7, 2], options=dict(options)))
    falls = cut = 0
    for k in range(120):
        actions = rng.uniform(-10, 30, (n, 1)) * [[1], [-1], [1], [-1]]  # pushed, so that some fall
        _, _, terminated, truncated, _ = both(lambda e: e.step(actions))
        done = terminated | truncated
        falls, cut = falls + int(terminated.sum()), cut + int(truncated.sum())
        if mode == "Disabled" and done.any():
            both(lambda e: e.reset(options={"reset_mask": done.copy()}))
        if k == 50:  # a partial reset of lanes 1 and 2, seeded
            both(lambda e: e.reset(seed=[None, 40, 41, None],
                                   options={"reset_mask": np.array([False, True, True, False])}))
    assert falls > 0 and cut > 0 and falls + cut > 2 * n  # many episodes ended, by falls and by the time limit


def test_vector_env_arguments_gymnasium_accepts():
    envs = gymnasium.make_vec(ENV_ID, num_envs=np.int64(3), vectorization_mode="vector_entry_point")
    assert envs.num_envs == 3
    obs, _ = envs.reset(seed=np.int64(4))
    single, _ = make().reset(seed=6)
    assert_array_equal(obs[2], single)  # lane i: the single env with seed + i
    with pytest.raises(ValueError, match=r"^seed: one per lane \(3\), got 2$"):
        envs.reset(seed=[1, 2])
    with pytest.raises(ValueError, match=r"^options.reset_mask: a numpy bool array of shape \(3,\)"):
        envs.reset(options={"reset_mask": [True, False, True]})
    with pytest.raises(ValueError, match=r"^options.reset_mask: at least one lane to reset, got none$"):
        envs.reset(options={"reset_mask": np.zeros(3, dtype=bool)})
    with pytest.raises(ValueError, match=r"^actions: expected real forces \(N\) of shape \(3, 1\)"):
        envs.step(np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"^autoreset_mode: one of \['NextStep', 'SameStep', 'Disabled'\]"):
        gymnasium.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode="sometimes")
    disabled = gymnasium.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", duration=0.02,
                                  autoreset_mode="Disabled")
    disabled.reset(seed=0)
    disabled.step(np.zeros((2, 1)))
    _, _, _, truncated, _ = disabled.step(np.zeros((2, 1)))
    assert truncated.all()
    with pytest.raises(RuntimeError, match=r"lanes \[0, 1\] ended; with autoreset_mode DISABLED reset them first"):
        disabled.step(np.zeros((2, 1)))
    partial = gymnasium.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", sensors=True)
    partial.reset(seed=0, options={"reset_mask": np.array([True, False, True])})
    with pytest.raises(RuntimeError, match=r"lanes \[1\] were never reset: reset them before step\(\)$"):
        partial.step(np.zeros((3, 1)))
    _, info = partial.reset(options={"reset_mask": np.array([False, True, False])})
    assert info["_t"].tolist() == [False, True, False]
    info["_t"][0] = True  # masks are the caller's to change (Gymnasium's _add_info does)
    assert partial.step(np.zeros((3, 1)))[4]["_ise"].all()


def test_rgb_array_frames_show_the_cart_move():
    """render_mode="rgb_array": uint8 frames of the cart (drawn by the artist of
    cpsmc's animations), one per call; a moving cart's frames differ, a frame of
    the same state is the same; RenderCollection gathers one per step."""
    from gymnasium.wrappers import RenderCollection

    env = RenderCollection(gymnasium.make(ENV_ID, render_mode="rgb_array"))
    env.reset(seed=0, options={"x0": [0.3, 0.0, 0.0, 0.0]})
    for _ in range(20):  # the pendulum falls, pushed the other way
        env.step(np.array([-30.0]))
    frames = env.render()
    assert len(frames) == 21 and all(f.shape == (250, 600, 3) and f.dtype == np.uint8 for f in frames)
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).sum() > 1000  # it moved
    venv = gymnasium.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", render_mode="rgb_array")
    venv.reset(seed=0, options={"x0": np.array([[0.2, 0, -1.0, 0], [-0.2, 0, 1.0, 0]])})
    left, right = venv.render()
    assert left.shape == right.shape == (250, 600, 3) and not np.array_equal(left, right)
    plain = gymnasium.make(ENV_ID)
    plain.reset(seed=0)
    assert plain.render() is None


def test_record_video_writes_a_video_of_an_episode(tmp_path):
    pytest.importorskip("moviepy", reason="gymnasium's RecordVideo writes with moviepy (not a test extra)")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(gymnasium.make(ENV_ID, render_mode="rgb_array", duration=0.5), str(tmp_path),
                      episode_trigger=lambda k: True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(np.array([5.0]))
        done = terminated or truncated
    env.close()
    assert [p.suffix for p in tmp_path.iterdir()] == [".mp4"]


def _episode_length(env, policy) -> tuple[int, bool]:
    obs, _ = env.reset(seed=0)
    steps = 0
    while True:
        obs, _, terminated, truncated, _ = env.step(policy(obs))
        steps += 1
        if terminated or truncated:
            return steps, bool(truncated)


def test_the_registered_episode_length_is_the_env_s_own():
    """spec.max_episode_steps is the default episode's periods, and
    TimeLimit (from make) and the env's own truncation end it at one step."""
    spec = gymnasium.spec(ENV_ID)
    assert spec.max_episode_steps == make().unwrapped.lanes.max_periods  # 10 s / Ts from the config
    wrapped, bare = make(), make(max_episode_steps=-1)  # -1: make adds no TimeLimit
    assert wrapped.spec.max_episode_steps == spec.max_episode_steps
    assert not any(type(e).__name__ == "TimeLimit" for e in _wrappers(bare))
    assert _episode_length(wrapped, cpsmc.policy("asta", wrapped)) == (spec.max_episode_steps, True)
    assert _episode_length(bare, cpsmc.policy("asta", bare)) == (spec.max_episode_steps, True)
    # Given to make_vec, the vector env ends its episodes there too (min with its duration, as TimeLimit does).
    with pytest.warns(UserWarning, match=r"episodes end after max_episode_steps=30 periods \(0.3 s\), before "
                                         r"duration=10 s; give max_episode_steps=1000"):
        vec = gymnasium.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", max_episode_steps=30)
    assert vec.unwrapped.lanes.max_periods == 30
    assert gymnasium.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                              duration=0.2).unwrapped.lanes.max_periods == 20
    with pytest.raises(ValueError, match="max_episode_steps: must be a whole number >= 1"):
        cpsmc.gym.CartPoleEnv(max_episode_steps=0)


def _wrappers(env):
    while isinstance(env, gymnasium.Wrapper):
        yield env
        env = env.env


def test_the_default_reward_charges_the_cart_s_distance_and_the_old_one_is_kept_by_name():
    centred, angle_only = make(), make(reward="angle_only")
    assert (centred.unwrapped.lanes.q_y, angle_only.unwrapped.lanes.q_y) == (1.0, 0.0)
    rewards = []
    for env in (centred, angle_only):
        env.reset(seed=0, options={"x0": [0.0, 0.0, 1.0, 0.0]})  # upright, at rest, 1 m off centre
        rewards.append(env.step(np.zeros(1))[1])
    ts = centred.unwrapped.lanes.Ts
    assert_allclose(rewards[1] - rewards[0], 1.0 * ts, rtol=1e-3)  # ∫y² dt over the period: (1 m)² · Ts
    assert make(reward="angle_only", q_y=2.0).unwrapped.lanes.q_y == 2.0  # a weight given beats the preset
    with pytest.raises(ValueError, match="reward: must be one of"):
        make(reward="fast")
    with pytest.raises(ValueError, match="q_y: must be a finite number"):
        make(q_y=True)


def test_a_normalised_action_is_the_force_over_its_limit():
    scaled, plain = make(normalize_action=True), make()
    assert scaled.action_space == gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
    with warnings.catch_warnings():  # (Gymnasium's notes on any unbounded observation space)
        warnings.filterwarnings("ignore", message=".*infinity.*")
        from gymnasium.utils.env_checker import check_env
        check_env(scaled.unwrapped, skip_render_check=True)
    for env in (scaled, plain):
        env.reset(seed=4)
    for a in (0.5, -0.25, 1.0):
        assert_array_equal(scaled.step(np.array([a], np.float32))[0], plain.step(np.array([30.0 * a]))[0])


def test_a_policy_acts_in_the_wrapped_env_s_action_space_or_refuses_in_one_line():
    from gymnasium.wrappers import ClipAction, NormalizeObservation, RescaleAction, TransformAction
    from gymnasium.wrappers import vector as vector_wrappers

    plain = make()
    forces = cpsmc.policy("asta", plain)
    rescaled = ClipAction(RescaleAction(make(), -1.0, 1.0))
    normalised = RescaleAction(make(normalize_action=True), 0.0, 10.0)
    for env, scale in ((rescaled, lambda u: u / 30.0), (normalised, lambda u: (u / 30.0 + 1.0) * 5.0)):
        policy = cpsmc.policy("asta", env)
        a, b = plain.reset(seed=2)[0], env.reset(seed=2)[0]
        forces.reset()
        for _ in range(300):  # the same trajectory, the actions in the wrapper's units
            u, action = forces(a), policy(b)
            assert env.action_space.contains(action) or isinstance(env, ClipAction)  # (ClipAction's: ±inf)
            assert_allclose(action, scale(u), rtol=1e-6, atol=1e-6)
            a, b = plain.step(u)[0], env.step(action)[0]
            assert_allclose(b, a, rtol=1e-5, atol=1e-6)
    vec = vector_wrappers.RescaleAction(gymnasium.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point"),
                                        -1.0, 1.0)
    obs, _ = vec.reset(seed=0)
    assert_allclose(cpsmc.policy("asta", vec)(obs) * 30.0, cpsmc.policy("asta", vec.env)(obs), rtol=1e-9)
    from gymnasium.wrappers import FrameStackObservation, RecordEpisodeStatistics

    assert cpsmc.policy("asta", RecordEpisodeStatistics(make())) is not None  # changes nothing a controller sees
    for env, name in ((NormalizeObservation(make()), "NormalizeObservation"),
                      (TransformAction(make(), lambda a: a ** 3, None), "TransformAction"),
                      (FrameStackObservation(make(), 3), "FrameStackObservation")):
        with pytest.raises(ValueError, match=f"cannot act through {name}") as err:
            cpsmc.policy("asta", env)
        assert "\n" not in str(err.value)


def test_num_threads_is_a_keyword_and_a_non_finite_action_changes_nothing():
    import numba

    envs = gymnasium.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", num_threads=1)
    assert envs.unwrapped.lanes.num_threads == 1
    assert gymnasium.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point").unwrapped \
        .lanes.num_threads == 1  # below 256 lanes: the lanes' own thread
    for bad in (0, numba.config.NUMBA_NUM_THREADS + 1, 1.5, True):
        with pytest.raises(ValueError, match=r"num_threads: must be a whole number in 1\.\.") as err:
            gymnasium.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", num_threads=bad)
        assert "\n" not in str(err.value)
    obs, _ = envs.reset(seed=0)
    lanes = envs.unwrapped.lanes
    before = (lanes.X.copy(), lanes.acc.copy(), lanes.periods.copy())
    with pytest.raises(ValueError, match="actions: must be finite"):
        envs.step(np.array([[1.0], [np.nan], [0.0]]))
    for was, now in zip(before, (lanes.X, lanes.acc, lanes.periods)):
        assert_array_equal(was, now)  # refused before any lane moved


def test_the_ppo_example_trains_with_sb3_or_says_it_needs_it(tmp_path):
    """examples/train_ppo.py: without Stable-Baselines3 (not a test extra) one
    line naming what to install; with it, a short run prints the table."""
    import importlib.util
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "examples" / "train_ppo.py"
    args = [sys.executable, str(script), "--steps", "64", "--envs", "1", "--episodes", "1"]
    proc = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    if importlib.util.find_spec("stable_baselines3") is None:
        assert proc.returncode == 2 and "needs Stable-Baselines3: pip install stable-baselines3" in proc.stderr
        assert "Traceback" not in proc.stderr
    else:
        assert proc.returncode == 0, proc.stderr
        assert "| asta (cpsmc.policy) |" in proc.stdout and "| ppo |" in proc.stdout
