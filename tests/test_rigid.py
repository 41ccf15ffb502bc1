"""The rigid-body cart (plant=pymunk): against the analytic upright model,
with its DC motors, its terminations, determinism and Table 2."""

import csv
import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader
from numpy.testing import assert_allclose

from cpsmc.core.drivetrain import DCMotor, Drivetrain
from cpsmc.core.metrics import MetricsAccumulator
from cpsmc.core.model import CartPoleModel, CartPoleParams
from cpsmc.numerics import kernels
from cpsmc.plants.ode import AnalyticPlant
from cpsmc.plants.rigid import RigidBodyCart, RigidCartParams
from tests.conftest import cli_refusal, columns, run_config, shared_run

PAPER = CartPoleParams(m=0.25, M=1.0, l=0.45, g=9.8)
# Validation setting: the force acts on the chassis and the wheels slide, so
# the rigid body has the analytic model's equations (up to the bob's J).
VALIDATION = ["plant.drivetrain=ideal", "plant.ground_friction=0"]


def _open_loop(plant, n_periods, u=0.0):
    metrics = MetricsAccumulator(plant.dt)
    states = [plant.state]
    for _ in range(n_periods):
        plant.advance(u, 10, metrics)
        states.append(plant.state)
    return np.array(states)


def test_open_loop_fall_matches_the_analytic_upright_model():
    x0 = (0.01, 0.0, 0.0, 0.0)
    rigid = RigidBodyCart(PAPER, RigidCartParams(ground_friction=0.0), 1e-3, drivetrain="ideal", x0=x0)
    ode = AnalyticPlant(CartPoleModel(PAPER, "upright"), 1e-3, x0=x0)
    a, b = _open_loop(rigid, 60), _open_loop(ode, 60)   # 0.6 s: θ grows from 0.01 to 0.11 rad
    assert b[-1, 0] > 0.1
    # Semi-implicit Euler at 1 ms and J = 1e-5 kg m² against RK4 on a point
    # mass: 1 % of each state's range covers both (measured: 0.3 %).
    for i in range(4):
        assert_allclose(a[:, i], b[:, i], rtol=0, atol=0.01 * np.abs(b[:, i]).max())


def test_lqr_closed_loop_matches_the_analytic_upright_model():
    common = ["controller=lqr", "duration=3", "log.rate_hz=100"]
    _, rigid = run_config("plant=pymunk", *VALIDATION, *common)
    _, ode = run_config("plant=ode", "plant.model=upright", "plant.dt=1e-3", "controller.Ts=0.01", *common)
    assert rigid.metrics["status"] == ode.metrics["status"] == "ok"
    for col in (1, 2, 3, 4):  # θ, θ̇, y, ẏ
        ref = ode.log[:, col]
        assert_allclose(rigid.log[:, col], ref, rtol=0, atol=0.02 * np.abs(ref).max())
    assert rigid.metrics["ise"] == pytest.approx(ode.metrics["ise"], rel=0.03)


def test_drivetrain_inverts_the_motor_model():
    motor = DCMotor(b_m=1e-4, tau_c=2e-3)
    for torque in (-0.3, -0.01, 0.0, 0.2):
        for omega in (-40.0, -1.0, 0.5, 60.0):
            V = motor.voltage_for(torque, omega)
            assert motor.wheel_torque(V, omega)[0] == pytest.approx(torque, abs=1e-12)
    drive = Drivetrain(motor, wheel_radius=0.04)
    V = drive.voltages(1000.0, np.zeros(2))
    assert np.all(V == motor.V_max) and drive.saturated.all() and np.all(drive.requested > motor.V_max)


@pytest.mark.parametrize("controller", ["lqr", "asta"])
def test_closed_loop_with_motors_stays_up(controller):
    exp, result = run_config("plant=pymunk", f"controller={controller}")
    assert exp.plant.drivetrain_kind == "motors"
    assert result.metrics["status"] == "ok"
    assert abs(result.log[-1, 1]) < 0.01
    log = columns(exp, result)
    volts = np.column_stack([log["V_front"], log["V_rear"]])
    assert np.abs(volts).max() <= 12.0 + 1e-12 and np.abs(volts).max() > 1.0


def test_same_config_gives_bit_identical_metrics():
    runs = [run_config("plant=pymunk", "controller=sta", "scenario=disturbance", "duration=4")[1]
            for _ in range(2)]
    assert json.dumps(runs[0].metrics) == json.dumps(runs[1].metrics)
    assert np.array_equal(runs[0].log, runs[1].log)


@pytest.mark.parametrize("scenario", ["uncertainty", "disturbance"])
def test_scenarios_act_on_the_rigid_body(scenario):
    _, nominal = run_config("plant=pymunk", "controller=lqr", "duration=5")
    _, other = run_config("plant=pymunk", "controller=lqr", f"scenario={scenario}", "duration=5")
    assert other.metrics["status"] == "ok"
    assert other.metrics["ise"] != nominal.metrics["ise"]


def test_pendulum_on_the_ground_ends_the_run_as_fell():
    # The paper's surface as printed cannot hold an upright pendulum.
    _, result = run_config("plant=pymunk", "controller=sta", "controller.surface=as_printed",
                           "controller.allow_unstable_surface=true", "metrics.theta_limit=3.1",
                           "duration=5")
    m = result.metrics
    assert m["status"] == "fell" and m["abort_reason"] == "pendulum hit the ground"
    assert 0.2 < m["fell_at_s"] < 5 and abs(result.log[-1, 1]) > math.pi / 2


def test_a_wheel_leaving_the_ground_ends_the_run():
    plant = RigidBodyCart(PAPER, RigidCartParams(wheelbase=0.2), 1e-3,
                          motor=DCMotor(V_max=200.0, gear=20.0), x0=(0.0, 0.0, 0.0, 0.0))
    taken, status = plant.advance(300.0, 500, MetricsAccumulator(1e-3))
    assert status == kernels.ST_WHEEL_LIFTED and taken < 500


def test_track_limit_ends_the_run_with_metrics():
    _, result = run_config("plant=pymunk", "controller=lqr", "metrics.y_limit=0.01", "x0=[0.1,0,0,0]")
    assert result.metrics["status"] == "aborted" and result.metrics["abort_reason"] == "track limit"
    assert result.metrics["ise"] > 0


BAD_RIGID = [
    (["plant.wheel_radius=0"], "plant.wheel_radius"),
    (["plant.ground_friction=-0.5"], "plant.ground_friction"),
    (["plant.motor.V_max=0"], "plant.motor.V_max"),
    (["plant.J=-1"], "plant.J"),
    (["plant.M=0.1"], "plant.wheel_mass"),
    (["plant.dt=0.02"], "controller.Ts"),
    (["plant.model=paper"], "plant.model"),
    (["plant.drivetrain=magic"], "plant.drivetrain"),
    (["+plant.motor.typo=1"], "plant.motor.typo"),
]


@pytest.mark.parametrize("overrides,key", BAD_RIGID)
def test_bad_rigid_body_input_is_one_line(tmp_path, overrides, key):
    out = tmp_path / "run"
    proc = cli_refusal("plant=pymunk", *overrides, f"hydra.run.dir={out}", cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in proc.stderr, proc.stderr
    assert not (out / "run.mcap").exists() and not (out / "metrics.json").exists()


def test_table2_sweep_writes_the_table_claims_and_fig10(tmp_path_factory):
    sweep = shared_run(tmp_path_factory, "-m", "experiment=table2")
    rows = list(csv.DictReader(open(sweep / "table.csv")))
    assert [(r["controller"], r["surface"]) for r in rows] == [
        ("fosmc", "preset"), ("sta", "preset"), ("asta", "preset"),
        ("fosmc", "as_printed"), ("sta", "as_printed"), ("asta", "as_printed")]
    assert all(r["status"] == "ok" for r in rows[:3])
    assert all(r["status"] == "fell" for r in rows[3:])  # docs/paper.md §3: falls in ~0.3 s
    assert all(float(r["ise_paper"]) > 0 for r in rows)
    table = (sweep / "table.md").read_text()
    assert "Table 2" in table and "as_printed" in table and "same sliding poles" in table
    assert "section 3.2" in (sweep / "claims.md").read_text()
    for name in ("fig_nominal.png", "fig_nominal_as_printed.png"):
        assert (sweep / name).stat().st_size > 10_000
    job = next(sweep.glob("4_*"))
    with open(job / "run.mcap", "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert "/drivetrain/motors" in topics
