"""Closed loops of the paper's controllers, and what the runs must guarantee."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from cpsmc.config.build import ConfigError, build
from cpsmc.config.compose import compose
from cpsmc.numerics import kernels
import cpsmc
from conftest import run_config

SLIDING = ["fosmc", "sta", "asta"]
SCENARIOS = ["nominal", "uncertainty", "disturbance"]


def theta_settles_before(result, t_limit, band=0.005):
    log = result.log
    outside = np.abs(log[:, kernels.L_THETA]) >= band
    last_out = log[outside, kernels.L_T].max() if outside.any() else 0.0
    return last_out < t_limit


@pytest.mark.parametrize("controller", SLIDING)
def test_paper_model_section_3_1_gains_converge_before_3s(controller):
    # The paper: "all three controllers can converge to zero in less than 3 seconds".
    _, result = run_config(f"controller={controller}", "plant.model=paper", "log.max_rate_hz=10000")
    assert result.metrics["status"] == "ok"
    assert theta_settles_before(result, 3.0)
    assert result.metrics["settling_time_s"] < 3.0


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("controller", SLIDING + ["lqr"])
def test_upright_with_designed_surface_stays_up(controller, scenario):
    exp, result = run_config(f"controller={controller}", f"scenario={scenario}",
                             "plant.model=upright")
    assert exp.controller.surface.hurwitz
    assert result.metrics["status"] == "ok", result.metrics
    assert abs(result.log[-1, kernels.L_THETA]) < 0.005


@pytest.mark.parametrize("controller", SLIDING)
def test_upright_with_paper_surface_falls_within_a_second(controller):
    _, result = run_config(f"controller={controller}", "plant.model=upright",
                           "controller.surface=as_printed", "controller.allow_unstable_surface=true")
    assert result.metrics["status"] == "fell"
    assert result.metrics["fell_at_s"] < 1.0
    assert result.metrics["ise"] is not None  # the metrics up to the fall


def test_paper_surface_on_upright_is_refused_without_the_flag():
    with pytest.raises(ConfigError, match=r"^controller\.c: surface .* not Hurwitz on the upright model"):
        build(compose(["plant.model=upright", "controller.surface=as_printed"]))


@pytest.mark.parametrize("controller", SLIDING)
def test_halving_the_step_changes_ise_by_less_than_1_percent(controller):
    _, coarse = run_config(f"controller={controller}", "plant.dt=2e-4")
    _, fine = run_config(f"controller={controller}", "plant.dt=1e-4")
    assert abs(fine.metrics["ise"] / coarse.metrics["ise"] - 1) < 0.01


def test_same_inputs_give_bit_identical_metrics():
    overrides = ("controller=asta", "scenario=disturbance", "plant.model=upright")
    _, a = run_config(*overrides)
    _, b = run_config(*overrides)
    assert json.dumps(a.metrics) == json.dumps(b.metrics)
    assert np.array_equal(a.log, b.log)


@pytest.mark.parametrize("controller", SLIDING + ["lqr"])
def test_fused_engine_equals_step_by_step_loop(controller):
    common = (f"controller={controller}", "scenario=uncertainty", "duration=4", "plant.dt=1e-3",
              "controller.Ts=1e-2", "plant.model=upright")
    _, fused = run_config(*common, "engine=fused")
    _, loop = run_config(*common, "engine=loop")
    assert np.array_equal(fused.log, loop.log)
    assert fused.metrics == loop.metrics


@pytest.mark.parametrize("cart", [
    ("controller=fosmc", "controller.Ts=1e-4", "hal.lag_s=0.01", "log.max_rate_hz=10000"),  # a step per period
    ("controller=asta", "controller.Ts=1e-3", "hal.latency_periods=3", "scenario=disturbance"),
    ("controller=sta", "controller.Ts=5e-4", "hal.latency_periods=2", "hal.lag_s=0.005", "scenario=uncertainty"),
    ("controller=fosmc", "controller.Ts=2e-3", "hal.latency_periods=2", "hal.lag_s=0.1"),  # falls mid-period
], ids=["lag", "latency", "both", "fall"])
def test_fused_engine_equals_the_loop_behind_transport_latency_and_actuator_lag(cart):
    """The simulated cart's latency and lag run in the fused kernel exactly as
    cpsmc.hal.sim.SimCart runs them under the loop: logs and metrics identical."""
    common = (*cart, "plant.model=upright", "plant.dt=1e-4", "duration=1.5")
    _, fused = run_config(*common, "engine=fused")
    _, loop = run_config(*common, "engine=loop")
    assert np.array_equal(fused.log, loop.log)
    assert fused.metrics == loop.metrics
    _, plain = run_config(*[c for c in common if not c.startswith(("hal.lag_s", "hal.latency"))])
    assert not np.array_equal(plain.log, fused.log)  # the actuator did act


def test_a_watchdog_that_trips_between_commands_is_not_fused():
    """hal.watchdog_s shorter than a period stops the motors mid-period: only the
    loop runs that. One of a whole period never trips (each command re-arms it
    at the step it would): that cart is fused, as the loop would run it."""
    common = ("controller=asta", "controller.Ts=1e-2", "plant.dt=1e-4", "duration=0.5")
    with pytest.raises(ConfigError, match="engine: fused is not possible here: .*hal.watchdog_s"):
        run_config(*common, "hal.watchdog_s=0.0099", "engine=fused")
    exp, _ = run_config(*common, "hal.watchdog_s=0.0099")  # engine=auto: the loop, whose cart's watchdog trips
    assert sum("watchdog" in what for _, what in exp.cart.events) >= 40
    _, fused = run_config(*common, "hal.watchdog_s=0.01", "engine=fused")
    exp, loop = run_config(*common, "hal.watchdog_s=0.01", "engine=loop")
    assert not any("watchdog" in what for _, what in exp.cart.events)
    assert np.array_equal(fused.log, loop.log) and fused.metrics == loop.metrics


TRAJECTORY_SCRIPT = """
import sys, numpy as np
from cpsmc.config.build import build
from cpsmc.config.compose import compose
exp = build(compose(sys.argv[2:]))
np.save(sys.argv[1], exp.run().log)
"""


def test_pure_python_path_equals_compiled_path(tmp_path):
    """The same kernels interpreted (NUMBA_DISABLE_JIT=1) and compiled."""
    overrides = ["controller=asta", "scenario=disturbance", "duration=0.3", "log.max_rate_hz=10000"]
    out = {}
    for mode in ("0", "1"):
        path = tmp_path / f"traj{mode}.npy"
        env = {**os.environ, "NUMBA_DISABLE_JIT": mode}
        subprocess.run([sys.executable, "-c", TRAJECTORY_SCRIPT, str(path), *overrides],
                       check=True, env=env, timeout=300)
        out[mode] = np.load(path)
    assert out["0"].shape == out["1"].shape
    np.testing.assert_allclose(out["0"], out["1"], rtol=0, atol=1e-9)


def test_asta_printed_law_freezes_alpha_and_shtessel_variant_does_not():
    printed = cpsmc.run("asta", duration=3, overrides=["controller.alpha0=0.6"])
    alpha = printed.trajectory["alpha"]
    # beta = 2 epsilon alpha is logged beside alpha, from the same period.
    np.testing.assert_allclose(printed.trajectory["beta"], 2 * 1.3 * alpha, rtol=1e-15)
    # |σ(0)| < μ0 so α falls at ω1 √(γ1/2) until it first drops to α_m, then stays.
    assert alpha[0] == pytest.approx(0.6)
    assert alpha.min() <= 0.25 and alpha.min() > 0.25 - 0.01
    frozen_from = np.argmax(alpha <= 0.25)
    assert np.all(alpha[frozen_from:] == alpha[frozen_from])
    variant = cpsmc.run("asta", duration=3, overrides={"controller.alpha0": 0.6,
                                                       "controller.adaptation": "shtessel",
                                                       "controller.eta": 0.5})
    # With η > 0, α rises again above α_m instead of staying frozen below it.
    alpha_v = variant.trajectory["alpha"]
    first_low = np.argmax(alpha_v <= 0.25)
    assert alpha_v[first_low] <= 0.25
    assert np.any(alpha_v[first_low:] > 0.25)


def test_divergence_ends_cleanly_with_status():
    # An absurd switching gain overflows the state to inf within a few steps.
    _, result = run_config("controller=fosmc", "controller.h=1e300", "controller.Ts=1e-2",
                           "plant.dt=1e-3", "metrics.theta_limit=1e308")
    assert result.metrics["status"] == "diverged"
    assert result.metrics["fell_at_s"] is not None and result.metrics["ise"] is None
    _, result = run_config("controller=fosmc", "controller.h=1e3", "controller.Ts=1e-2",
                           "plant.model=upright")
    assert result.metrics["status"] == "fell"


def test_controller_sees_design_model_not_changed_plant():
    exp = build(compose(["scenario=uncertainty"]))
    before = exp.controller.surface.Keq.copy()
    exp.run()
    assert np.array_equal(exp.controller.surface.Keq, before)
    assert exp.design_model.params.m == 0.25
    after = exp.plant.events.params_at(exp.plant.k)
    assert after.m == pytest.approx(0.4)
    assert after.M == pytest.approx(1.6)


@pytest.mark.parametrize("bad", [{"lag_s": -1.0}, {"lag_s": float("nan")}, {"latency_periods": -1},
                                 {"latency_periods": 1.5}], ids=["negative-lag", "nan-lag", "negative", "fraction"])
def test_a_simulated_cart_built_in_python_refuses_an_actuator_it_cannot_be(bad):
    from cpsmc.hal.sim import SimCart

    exp, _ = run_config("duration=0.05")
    with pytest.raises(ValueError, match=f"{next(iter(bad))}: must be"):
        SimCart(exp.plant, exp.settings, **bad)
