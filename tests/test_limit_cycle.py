"""The actuator lag (hal.lag_s) and experiment=limit_cycle: the relay's
describing function against a textbook answer, and against the closed loop."""

import csv
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from cpsmc.common.errors import ConfigError
from cpsmc.config.build import build
from cpsmc.config.compose import compose
from cpsmc.studies.describing import predict
from tests.conftest import shared_run


def test_the_textbook_relay_cycle_behind_two_equal_lags():
    # σ̇ = x2 / ... : the plant 1/(s(τs + 1)) as states (σ, w), w' = (F - w)/τ, σ' = w;
    # behind an actuator lag of the same τ, G(s) = 1/(s(τs+1)²): the relay's cycle is at
    # ω = 1/τ with σ's amplitude 4h/π·|G(j/τ)| = 2hτ/π (harmonic balance, exact for this G).
    tau, h = 0.02, 3.0
    A = np.array([[0.0, 1.0], [0.0, -1.0 / tau]])
    B = np.array([0.0, 1.0 / tau])
    cycle = predict(A, B, S=np.array([1.0, 0.0]), Keq=np.zeros(2), inv_b=1.0, h=h, lag_s=tau,
                    delay_s=0.0, omega_max=1e5)
    assert_allclose(cycle["freq_hz"], 1.0 / tau / (2 * math.pi), rtol=1e-6)
    assert_allclose(cycle["sigma_amp"], 2 * h * tau / math.pi, rtol=1e-6)
    # Without the actuator lag, 1/(s(τs+1)) never reaches -180°: no finite-frequency cycle.
    assert predict(A, B, np.array([1.0, 0.0]), np.zeros(2), 1.0, h, 0.0, 0.0, 1e5) is None


def test_the_lag_is_first_order_and_exact_over_each_step():
    exp = build(compose(["hal.lag_s=0.01", "plant.dt=0.001"]))
    cart = exp.cart
    cart.activate(0.0)
    cart.force = 2.0
    impulse = sum(cart._step_force() for _ in range(50)) * 0.001  # N·s over 50 ms
    t, tau = 0.05, 0.01
    assert_allclose(cart.lagged, 2.0 * (1 - math.exp(-t / tau)), rtol=1e-12)
    assert_allclose(impulse, 2.0 * (t - tau * (1 - math.exp(-t / tau))), rtol=1e-12)


@pytest.mark.parametrize("override, message", [
    ("hal.lag_s=-0.01", "hal.lag_s"),
    ("hal.lag_s=0.01 plant=pymunk", "motors"),
])
def test_a_bad_lag_is_refused_in_one_line(override, message):
    from cpsmc.app.api import run

    with pytest.raises(ConfigError, match=message):
        run(overrides=override.split() + ["duration=0.01"])


def test_a_lagged_run_takes_the_loop_and_chatters_slower():
    from cpsmc.app.api import run

    base = ["controller=fosmc", "plant.model=upright", "plant.dt=1e-4", "controller.Ts=1e-4", "duration=2",
            "log.max_rate_hz=10000"]
    plain, lagged = run(overrides=base).metrics, run(overrides=base + ["hal.lag_s=0.01"]).metrics
    assert plain["chatter_freq_hz"] > 4000  # switching at the control rate
    assert 100 < lagged["chatter_freq_hz"] < 400  # a limit cycle of the lag


def test_the_study_end_to_end(tmp_path_factory):
    """The whole study, as docs/studies.md quotes it (the run tests/test_docs.py checks)."""
    sweep = shared_run(tmp_path_factory, "-m", "experiment=limit_cycle")
    rows = list(csv.DictReader(open(sweep / "limit_cycle.csv")))
    lags = (0.002, 0.005, 0.01, 0.02, 0.05)
    assert sorted((float(r["Ts"]), float(r["lag_s"])) for r in rows) == [(ts, lag) for ts in (1e-4, 5e-4)
                                                                         for lag in lags]
    up = [r for r in rows if r["status"] == "ok"]
    assert len(up) >= 6, rows
    for r in up:
        # Harmonic balance keeps only the fundamental of a linearised loop: the
        # full study (cpsmc.studies.describing) agrees within 15 % on frequency, 24 % on
        # σ's amplitude; these bounds leave a margin over those.
        assert abs(float(r["freq_error"])) < 0.2, r
        assert abs(float(r["sigma_amp_error"])) < 0.3, r
    # The longer lag, the slower cycle, in prediction and in simulation.
    for ts in (1e-4, 5e-4):
        mine = sorted((r for r in up if float(r["Ts"]) == ts), key=lambda r: float(r["lag_s"]))
        assert len(mine) >= 3
        for faster, slower in zip(mine, mine[1:]):
            assert float(slower["df_freq_hz"]) < float(faster["df_freq_hz"])
            assert float(slower["sim_freq_hz"]) < float(faster["sim_freq_hz"])
    text = (sweep / "limit_cycle.md").read_text()
    assert f"Over the {len(up)} runs that stayed up" in text
    assert (sweep / "fig_limit_cycle.png").stat().st_size > 10_000
