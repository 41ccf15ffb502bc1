"""hal=sim sensors and the estimator: ideal sensors change nothing, realistic
ones still hold the pendulum on both plants, the estimate tracks the truth."""

import math

import numpy as np
import pytest

from cpsmc.hal.can.protocol import crc8
from cpsmc.hal.sensors import specific_force
from tests.conftest import columns, run_config

UPRIGHT_100HZ = ["plant=ode", "plant.model=upright", "plant.dt=1e-3", "controller.Ts=0.01"]


def test_ideal_sensors_reproduce_the_earlier_runs_bit_for_bit():
    _, before = run_config("controller=asta", "scenario=disturbance", "duration=4")
    _, through_hal = run_config("controller=asta", "scenario=disturbance", "duration=4",
                                "hal=sim", "hal.sensors=ideal")
    assert np.array_equal(before.log, through_hal.log) and before.metrics == through_hal.metrics


def test_specific_force_at_rest_points_along_gravity():
    for theta in (-0.3, 0.0, 0.2):
        f_t, f_u = specific_force([theta, 0.0, 0.0, 0.0], 0.0, 0.0, 0.05, 9.8)
        assert math.atan2(-f_t, f_u) == pytest.approx(theta, abs=1e-12)
        assert math.hypot(f_t, f_u) == pytest.approx(9.8)


def _estimate_error(result, exp):
    log = columns(exp, result)
    names = ("theta", "dtheta", "y", "dy")
    return np.column_stack([log[f"estimate.{n}"] - log[n] for n in names])


def test_estimate_tracks_the_true_state_with_noiseless_sensors():
    exp, result = run_config(*UPRIGHT_100HZ, "controller=lqr", "hal.sensors=realistic",
                             "hal.sensor.gyro_noise=0", "hal.sensor.gyro_bias=0",
                             "hal.sensor.accel_noise=0", "hal.sensor.accel_bias=0",
                             "hal.sensor.imu_latency_s=0", "duration=5")
    err = _estimate_error(result, exp)[50:]  # after the filters' first half second
    assert result.metrics["status"] == "ok"
    # What remains: the cart's acceleration in the accelerometer, removed only
    # as well as the encoder's velocity filter estimates it (measured 0.013
    # rad at worst), and the encoder's 0.12 mm quantum (measured 0.2 mm).
    assert np.abs(err[:, 0]).max() < 0.02 and np.abs(err[:, 2]).max() < 1e-3


@pytest.mark.parametrize("plant", [UPRIGHT_100HZ, ["plant=pymunk"]], ids=["ode", "pymunk"])
@pytest.mark.parametrize("controller", ["lqr", "asta"])
def test_realistic_sensors_still_hold_the_pendulum(plant, controller):
    exp, result = run_config(*plant, f"controller={controller}", "hal.sensors=realistic")
    assert result.metrics["status"] == "ok"
    err = _estimate_error(result, exp)
    assert np.sqrt(np.mean(err[:, 0] ** 2)) < 0.02  # rad
    assert abs(result.log[-1, 1]) < 0.05


def test_realistic_runs_are_reproducible_from_the_seed():
    runs = [run_config(*UPRIGHT_100HZ, "controller=sta", "hal.sensors=realistic", "duration=2", f"seed={s}")[1]
            for s in (3, 3, 4)]
    assert np.array_equal(runs[0].log, runs[1].log)
    assert not np.array_equal(runs[0].log, runs[2].log)


def test_crc8_check_value():
    assert crc8(b"123456789") == 0x4B


def test_alpha_beta_gains_keep_their_continuous_time_poles_at_any_period():
    from cpsmc.hal.estimator import alpha_beta_at
    assert alpha_beta_at(0.01, 0.7, 0.35, 0.01) == (0.7, 0.35)  # the tuned period: as tuned
    there = alpha_beta_at(0.001, 0.7, 0.35, 0.01)
    assert there[0] < 0.2 and there[1] < 0.01  # ten times the rate: much smaller steps
    np.testing.assert_allclose(alpha_beta_at(0.01, *there, 0.001), (0.7, 0.35), rtol=1e-12)


def test_the_estimate_is_as_good_at_1khz_as_at_100hz():
    # Per-step alpha-beta gains used as they are at 1 kHz made the velocity
    # filter ten times faster: LQR's ISE was 13x that at 100 Hz.
    ise = {}
    for Ts in ("0.01", "0.001"):
        exp, result = run_config("plant=ode", "plant.model=upright", "plant.dt=1e-3", f"controller.Ts={Ts}",
                                 "controller=lqr", "hal.sensors=realistic", "duration=5")
        assert result.metrics["status"] == "ok"
        ise[Ts] = result.metrics["ise"]
    assert ise["0.001"] == pytest.approx(ise["0.01"], rel=0.2)
