"""The batched path equals the single-run path, lane by lane, for every controller."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from cpsmc import kernels
from cpsmc.batch import run_batch
from cpsmc.build import build
from cpsmc.config import compose
from cpsmc.model import CartPoleModel, CartPoleParams
from cpsmc.plants.ode import AnalyticPlant


@pytest.mark.parametrize("controller", ["fosmc", "sta", "asta", "lqr"])
def test_each_lane_reproduces_its_single_run(controller, rng):
    n = 6
    thetas = rng.uniform(-0.15, 0.15, n)
    cart_masses = rng.uniform(0.8, 1.3, n)
    pulses = rng.uniform(-5, 5, n)
    common = ["plant.model=upright", "plant.dt=1e-3", "duration=3", f"controller={controller}",
              "scenario=disturbance", "scenario.start_s=1.0", "log.rate_hz=100", "engine=fused"]
    singles = []
    for th, M, f in zip(thetas, cart_masses, pulses):
        # The controller keeps its nominal design; only the true plant differs.
        exp = build(compose([*common, f"scenario.amplitude_N={f}"]))
        true_model = CartPoleModel(CartPoleParams(M=M), "upright")
        exp.plant = AnalyticPlant(true_model, 1e-3, x0=(th, 0, 0, 0), scenario=exp.scenario)
        singles.append(exp.run())
    exp = build(compose(common))
    events = exp.plant.events
    X0 = np.column_stack([thetas, np.zeros(n), np.zeros(n), np.zeros(n)])
    P = np.array([CartPoleModel(CartPoleParams(M=M), "upright").packed() for M in cart_masses])
    s = exp.settings
    batch = run_batch(exp.controller, X0, P, pulses, s.dt, s.n_steps,
                      pulse_steps=(events.k_pulse0, events.k_pulse1), log_every=s.log_every,
                      log_rows=s.n_steps // s.log_every + 1)
    for i, single in enumerate(singles):
        assert batch.status[i] == single.status_code == kernels.ST_RUNNING
        log = batch.logs[i, :batch.rows[i]]
        assert len(log) == len(single.log) - 1  # the single run adds a final row at t_end
        assert_allclose(log, single.log[:-1], rtol=0, atol=1e-9)
        assert_allclose(batch.x[i], single.log[-1, 1:5], rtol=0, atol=1e-9)
        assert batch.acc[i, kernels.A_ISE_THETA] == pytest.approx(single.metrics["ise"], abs=1e-12)
