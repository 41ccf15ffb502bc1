"""The controller contract, held against every registered controller.

Like python-can's back-to-back suite over interfaces: one parametrised suite
that cpsmc's own laws, the two added only through the contract (fosmc_bl,
twisting) and a plug-in installed through a real entry point (powerrate,
examples/cpsmc-powerrate, see conftest.py) all pass.
"""

import copy
import dataclasses
import json

import numpy as np
import pytest

from cpsmc.common.errors import ConfigError
from cpsmc.config.build import build
from cpsmc.config.compose import compose
from cpsmc.config.explain import one_line
from cpsmc.controllers import CONTROLLERS
from cpsmc.core.model import CartPoleModel, CartPoleParams
from cpsmc.engine.batch import run_batch
from cpsmc.numerics import kernels
from cpsmc.plants.ode import AnalyticPlant

NAMES = CONTROLLERS.names()
UPRIGHT = ["plant.model=upright", "plant.dt=1e-3", "controller.Ts=1e-3"]
from tests.wallclock import once_more_after_a_stall


def test_the_registry_holds_builtins_contract_laws_and_the_plugin():
    assert NAMES[:4] == ["fosmc", "sta", "asta", "lqr"]
    assert {"fosmc_bl", "twisting", "powerrate"} <= set(NAMES)
    assert CONTROLLERS.get("powerrate").__module__ == "cpsmc_powerrate.laws"


@pytest.mark.parametrize("name", NAMES)
def test_output_is_finite_at_the_origin_and_at_random_states(name, rng):
    exp = build(compose([f"controller={name}", *UPRIGHT]))
    ctrl = exp.controller
    assert np.isfinite(ctrl.update(np.zeros(4)))
    for x in rng.uniform([-0.5, -2, -1, -2], [0.5, 2, 1, 2], (20, 4)):
        u = ctrl.update(x)
        assert np.isfinite(u) and np.all(np.isfinite(ctrl.diag)) and np.all(np.isfinite(ctrl.state))


@pytest.mark.parametrize("name", NAMES)
def test_upright_pendulum_stays_up_under_every_law(name):
    exp = build(compose([f"controller={name}", *UPRIGHT, "duration=5", "scenario=disturbance"]))
    result = exp.run()
    assert result.metrics["status"] == "ok", result.metrics
    assert abs(result.log[-1, kernels.L_THETA]) < 0.02


@pytest.mark.parametrize("name", NAMES)
def test_fused_engine_is_bit_identical_to_the_python_loop(name):
    common = [f"controller={name}", *UPRIGHT[:2], "controller.Ts=1e-2", "duration=2",
              "scenario=uncertainty", "scenario.start_s=1"]
    fused = build(compose([*common, "engine=fused"])).run()
    loop = build(compose([*common, "engine=loop"])).run()
    assert np.array_equal(fused.log, loop.log)
    assert fused.metrics == loop.metrics


@pytest.mark.parametrize("name", NAMES)
def test_a_batched_lane_is_bit_identical_to_its_single_run(name, rng):
    n = 4
    thetas = rng.uniform(-0.15, 0.15, n)
    cart_masses = rng.uniform(0.8, 1.3, n)
    pulses = rng.uniform(-5, 5, n)
    common = [f"controller={name}", *UPRIGHT[:2], "duration=2", "scenario=disturbance",
              "scenario.start_s=1.0", "log.rate_hz=100", "engine=fused"]
    composed = compose(common)  # the lanes differ in values only: each single run sets its own on a copy
    singles = []
    for th, M, f in zip(thetas, cart_masses, pulses):
        cfg = copy.deepcopy(composed)
        cfg.scenario.amplitude_N = float(f)
        exp = build(cfg)
        true_model = CartPoleModel(CartPoleParams(M=M), "upright")  # the design stays nominal
        exp.plant = AnalyticPlant(true_model, 1e-3, x0=(th, 0, 0, 0), scenario=exp.scenario)
        singles.append(exp.run())
    cfg = copy.deepcopy(composed)
    cfg.scenario.amplitude_N = 1.0
    exp = build(cfg)
    sched = exp.plant.events
    X0 = np.column_stack([thetas, np.zeros((n, 3))])
    P = np.array([CartPoleModel(CartPoleParams(M=M), "upright").packed() for M in cart_masses])
    s = exp.settings
    batch = run_batch(exp.controller, X0, sched.k, np.repeat(P[:, None], len(sched.k), axis=1),
                      pulses[:, None] * sched.force[None, :], s.dt, s.n_steps, log_every=s.log_every,
                      log_rows=s.n_steps // s.log_every + 1)
    for i, single in enumerate(singles):
        assert batch.status[i] == single.status_code
        log = batch.logs[i, :batch.rows[i]]
        assert len(log) == len(single.log) - 1  # the single run adds a final row at t_end
        assert np.array_equal(log, single.log[:-1])
        assert np.array_equal(batch.x[i], single.log[-1, 1:5])
        assert batch.acc[i, kernels.A_ISE_THETA] == single.metrics["ise"]


@pytest.mark.parametrize("name", NAMES)
def test_bad_gains_fail_in_one_line_naming_the_key(name):
    cls = CONTROLLERS.get(name)
    floats = [f for f, tp, d in cls.fields() if isinstance(d, float)]
    assert floats, f"{name} has no float gain to test"
    for field in floats:
        with pytest.raises(ConfigError) as err:
            build(compose([f"controller={name}", f"controller.{field}=nan"]))
        message = one_line(err.value)
        assert message.startswith(f"controller.{field}: ") and "\n" not in message, message
    with pytest.raises(Exception) as err:
        compose([f"controller={name}", "controller.no_such_gain=1"])
    assert "controller.no_such_gain" in one_line(err.value)


@pytest.mark.parametrize("name", NAMES)
def test_describe_round_trips_through_the_config(name):
    exp = build(compose([f"controller={name}", "plant.model=upright"]))
    desc = exp.controller.describe()
    assert desc["name"] == name
    overrides = [f"controller={name}", "plant.model=upright",
                 f"controller.Ts={desc['Ts']!r}", f"controller.c={json.dumps(desc['c'])}"]
    overrides += [f"controller.{k}={json.dumps(v) if not isinstance(v, str) else v}"
                  for k, v in desc["gains"].items()]
    again = build(compose(overrides)).controller
    assert again.describe() == desc
    assert np.array_equal(again.gains, exp.controller.gains)
    assert np.array_equal(again.state, exp.controller.state)


@pytest.mark.parametrize("name", NAMES)
def test_one_second_over_the_virtual_can_cart(name):
    from tests.wallclock import run_hil

    overrides = [f"controller={name}", "hal=can", "duration=1", f"hal.can.channel=contract_{name}"]
    metrics, loop, cart = once_more_after_a_stall(lambda attempt: run_hil(build(compose(overrides))),
                                                  good=lambda r: r[0]["status"] == "ok", loop=lambda r: r[1])
    assert metrics["status"] == "ok", (metrics.get("abort_reason"), loop)
    # every period ran, or was skipped after a late wake-up (a machine stall; counted)
    assert loop["cycles"] + loop["skipped_periods"] == 100
    assert metrics["cart"]["rejected_frames"] == {} or sum(metrics["cart"]["rejected_frames"].values()) == 0


def test_gains_schema_comes_from_the_class_alone():
    # No YAML for the plug-in in cpsmc's conf/: the schema is its Gains.
    cfg = compose(["controller=powerrate", "controller.k=2.5"])
    assert cfg.controller.k == 2.5 and cfg.controller.a == 0.5
    defaults = {f.name: f.default for f in dataclasses.fields(CONTROLLERS.get("powerrate").Gains)}
    assert {k: cfg.controller[k] for k in defaults} == {**defaults, "k": 2.5}


def test_plugin_check_refuses_its_own_bad_values():
    with pytest.raises(ConfigError, match=r"^controller\.a: must be between 0 and 1"):
        build(compose(["controller=powerrate", "controller.a=1.5"]))
