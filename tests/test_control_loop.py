"""The one control loop: its safety checks in simulated time (no sleeping),
faults on the simulated cart, the skeleton backend of docs/backend.md, the
real-time options, and sessions against one cart process."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cpsmc.config.build import ConfigError, build
from cpsmc.config.compose import compose
from cpsmc.core.metrics import CHATTER_KEYS
from cpsmc.engine.closed_loop import loop_settings
from cpsmc.engine.control_loop import CART_STOP, DIED, MOTOR_SILENT, STALE, ControlLoop, LoopSettings
from cpsmc.hal.base import SimClock
from cpsmc.hal.faults import FaultSpec, FaultyCart
from cpsmc.hal.sim import SimCart
from cpsmc.numerics import kernels
from tests.conftest import cli_in_process
from tests.test_reliability import missing_periods, skipped_periods
from tests.wallclock import once_more_after_a_stall

ROOT = Path(__file__).resolve().parents[1]
AT_100HZ = ["controller=asta", "plant.model=upright", "plant.dt=1e-3", "controller.Ts=0.01"]


def _loop(overrides=(), fault=None, clock=None, duration=3.0):
    """A ControlLoop on the simulated cart of ``overrides`` (100 Hz, upright)."""
    exp = build(compose([*AT_100HZ, f"duration={duration}", *overrides]))
    cart = SimCart(exp.plant, exp.settings)
    if fault is not None:
        cart = FaultyCart(cart, fault)
    loop = ControlLoop(cart, exp.controller, loop_settings(exp.settings), clock or SimClock())
    return loop, cart


class HiccupClock(SimClock):
    """Simulated time in which the controller, once, wakes ``pause_s`` late."""

    def __init__(self, pause_at: float, pause_s: float):
        super().__init__()
        self.pause_at, self.pause_s, self.paused = pause_at, pause_s, False

    def sleep_until(self, t):
        if not self.paused and t >= self.pause_at:
            self.paused = True
            self.t = t + self.pause_s
            return self.t
        return super().sleep_until(t)


def test_a_controller_paused_50_ms_is_a_missed_deadline_not_a_silent_cart():
    loop, cart = _loop(clock=HiccupClock(1.0, 0.05))
    result = loop.run()
    assert result.reason is None and result.status_code == kernels.ST_RUNNING
    assert result.loop["skipped_periods"] == 5 and result.loop["missed_deadlines"] == 5
    assert result.loop["stale_periods"] == 0
    assert result.cycles == 300 - 5


def test_a_stall_in_the_last_periods_counts_only_the_periods_left():
    loop, cart = _loop(clock=HiccupClock(2.97, 0.5), duration=3.0)  # 50 periods late, 3 left
    result = loop.run()
    assert result.loop["skipped_periods"] == 3 and result.cycles == 297
    assert result.cycles + result.loop["skipped_periods"] == 300


def test_a_wall_clock_test_reruns_once_after_a_measured_stall_and_says_so(monkeypatch, request):
    import warnings

    from tests import wallclock
    from tests.wallclock import StallRerun

    steal = iter([100.0, 100.25])  # /proc/stat's steal before and after the first run, s
    monkeypatch.setattr(wallclock, "steal_s", lambda: next(steal))
    attempts = []

    def run(attempt):
        attempts.append(attempt)
        loop = {"period_s": 0.01, "cycles": 98, "skipped_periods": 2, "stale_periods": 0, "jitter_max_s": 0.004}
        return {"ok": attempt == 1, "loop": loop}

    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("error")  # (a -W error run: the rerun is still said, not raised)
        assert once_more_after_a_stall(run, good=lambda r: r["ok"], loop=lambda r: r["loop"])["ok"]
    assert attempts == [0, 1]
    figures = "{'skipped_periods': 2, 'period_s': 0.01, 'steal_s': 0.25}"  # (a wake 4 ms late is no stall)
    assert [(w.category, str(w.message)) for w in said] == [
        (StallRerun, f"{request.node.nodeid}: run once more after a stall seen by its loop: {figures}")]
    assert said[0].filename == __file__  # (where the test asked for the rerun)
    # A stall only the test measured (a starved load thread), on a machine whose kernel tells no steal time.
    monkeypatch.setattr(wallclock, "steal_s", lambda: None)
    with pytest.warns(StallRerun, match="seen by the test's own measure: {}$"):
        assert once_more_after_a_stall(lambda attempt: attempt, good=lambda r: r == 1, loop=lambda r: None,
                                       starved=lambda r: True) == 1
    # No stall measured: the first result stands (its assertions fail the test), and nothing is said.
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        first = once_more_after_a_stall(lambda attempt: {"ok": False, "attempt": attempt},
                                        good=lambda r: r["ok"], loop=lambda r: {"cycles": 100})
    assert first == {"ok": False, "attempt": 0} and said == []


@pytest.mark.parametrize("pause_at", [1.0, 0.0])
def test_periods_a_stalled_loop_skipped_are_a_logged_event_and_the_only_holes(tmp_path, pause_at):
    """A reader of the log tells a stall from lost data: every hole in the
    state rows is a ``skipped`` event of exactly that many periods, also
    when the stall comes before the first period (no row before it)."""
    from cpsmc.engine.control_loop import LoopHooks
    from cpsmc.io.mcapread import read_json_topics
    from cpsmc.io.recorder import RunRecorder

    exp = build(compose([*AT_100HZ, "duration=2"]))
    with RunRecorder(tmp_path / "run.mcap", "{}", [], 0) as recorder:
        loop = ControlLoop(SimCart(exp.plant, exp.settings), exp.controller, loop_settings(exp.settings),
                           HiccupClock(pause_at, 0.05), hooks=LoopHooks(sink=recorder.write_rows, on_skip=recorder.skipped))
        result = loop.run()
    topics = read_json_topics(tmp_path / "run.mcap", ["/cartpole/state", "/scenario/events"])
    times = np.array([m["t"] for m in topics["/cartpole/state"]])
    periods = np.round(times / 0.01).astype(int)
    skipped = skipped_periods(topics["/scenario/events"], periods[-1])
    first = round(pause_at / 0.01)
    assert skipped == set(range(first, first + 5)) and result.loop["skipped_periods"] == 5
    assert missing_periods(periods) == skipped


def test_a_silent_cart_after_a_controller_pause_still_stops_within_two_periods():
    loop, cart = _loop(fault=FaultSpec("sensor_silent", 0.0, 1.5), clock=HiccupClock(1.0, 0.05))
    result = loop.run()
    assert result.reason == STALE
    assert result.t_end - result.t0 == pytest.approx(1.5 + 2 * 0.01)


@pytest.mark.parametrize("kind, reason, by, stop_s", [
    ("sensor_silent", STALE, "controller", 0.02),       # > 2 unanswered periods: the 3rd period stops
    ("sensor_stuck", STALE, "controller", 0.02),
    ("motor_dead", MOTOR_SILENT, "controller", 0.05),   # no status for max(5 Ts, 30 ms)
    ("controller_dead", DIED, "cart", 0.04),            # the watchdog, 50 ms after the last command at 0.99 s
])
def test_faults_on_the_simulated_cart_end_as_on_can_and_deterministically(kind, reason, by, stop_s):
    runs = [build(compose([*AT_100HZ, "duration=3", f"hal/fault={kind}"])).run() for _ in range(2)]
    m = runs[0].metrics
    assert m["status"] == "aborted" and m["abort_reason"] == reason
    assert m["fault"]["detected_by"] == by
    assert m["fault"]["time_to_safe_stop_s"] == pytest.approx(stop_s, abs=1e-9)
    assert runs[0].metrics == runs[1].metrics
    assert np.array_equal(runs[0].log, runs[1].log, equal_nan=True)


def test_motors_are_zero_after_a_safety_stop_and_a_dead_controller_leaves_the_watchdog_to_act():
    loop, cart = _loop(fault=FaultSpec("sensor_silent", 0.0, 1.0))
    loop.run()
    assert cart.cart.force == 0.0 and cart.cart.state == 3  # latched EmergencyStop
    loop, cart = _loop(fault=FaultSpec("controller_dead", 0.0, 1.0))
    result = loop.run()
    assert result.reason == DIED
    assert cart.cart.force == 0.0
    assert [e for e in cart.cart.events if e[1].startswith("watchdog")][0][0] == pytest.approx(1.04)


def test_a_dead_motor_driver_delivers_no_torque_from_the_fault_on():
    loop, cart = _loop(fault=FaultSpec("motor_dead", 0.0, 1.0))
    result = loop.run()
    row = result.log[np.searchsorted(result.log[:, kernels.L_T], 1.02)]
    assert row[kernels.L_U] != 0.0           # the controller still commands ...
    assert cart.cart.force == 0.0            # ... but nothing reaches the wheels


def test_the_cart_stopping_itself_ends_the_run_with_its_reason():
    loop, cart = _loop()
    read = cart.read

    def stopping_read(t):
        frame = read(t)
        frame.cart_stop = "reason 1" if t >= 0.5 else None
        return frame

    cart.read = stopping_read
    result = loop.run()
    assert result.reason == CART_STOP and result.t_end == pytest.approx(0.5)


def test_hal_sim_wall_clock_runs_the_simulated_cart_in_real_time():
    def run(attempt):
        t = time.perf_counter()
        return build(compose([*AT_100HZ, "duration=0.5", "hal.clock=wall"])).run(), time.perf_counter() - t

    # A stall past the simulated driver's watchdog stops the cart (as a real one would): once more.
    r, elapsed = once_more_after_a_stall(run, good=lambda r: r[0].metrics["status"] == "ok",
                                         loop=lambda r: r[0].metrics.get("loop"))
    assert r.metrics["status"] == "ok", r.metrics.get("abort_reason")
    assert r.metrics["loop"]["clock"] == "wall" and r.metrics["loop"]["cycles"] + r.metrics["loop"]["skipped_periods"] == 50
    assert 0.45 < elapsed < 5.0


def test_wall_clock_only_options_are_refused_on_the_simulated_clock():
    with pytest.raises(ConfigError, match=r"^hal.realtime.priority: must be unset with hal.clock=sim"):
        build(compose([*AT_100HZ, "hal.realtime.priority=10"]))
    with pytest.raises(ConfigError, match=r"^hal.realtime.cpu: must be one of this process's CPUs"):
        build(compose([*AT_100HZ, "hal.clock=wall", "hal.realtime.cpu=999"]))
    with pytest.raises(ConfigError, match=r"^hal.fault.kind: must be a fault of the cart"):
        build(compose([*AT_100HZ, "hal/fault=drop_5pct"]))


def test_a_realtime_option_the_os_refuses_is_refused_in_one_line(monkeypatch):
    from cpsmc.hal import realtime
    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with pytest.raises(ConfigError) as exc:
        realtime.check(realtime.RealtimeOptions(priority=10))
    assert str(exc.value).startswith("hal.realtime.priority: SCHED_FIFO is not permitted here")
    assert "\n" not in str(exc.value)


def test_realtime_options_are_applied_for_the_loop_and_undone():
    from cpsmc.hal import realtime
    affinity = os.sched_getaffinity(0)
    cpu = min(affinity)
    with realtime.realtime(realtime.RealtimeOptions(cpu=cpu)) as applied:
        assert os.sched_getaffinity(0) == {cpu}
    assert applied["cpu"] == cpu and os.sched_getaffinity(0) == affinity


# --- the skeleton backend of docs/backend.md -----------------------------------------------
@pytest.mark.parametrize("silent_from", [None, 1.0])
def test_the_skeleton_backend_in_the_docs_runs_and_its_safety_holds(silent_from):
    from cpsmc.hal.estimator import StateEstimator
    from cpsmc.hal.sensors import SensorSpec

    from fakecart import FakeDevice, MyCart

    exp = build(compose([*AT_100HZ, "duration=2"]))
    device = FakeDevice(exp, silent_from)
    settings = LoopSettings(Ts=0.01, duration_s=2.0)
    estimator = StateEstimator(SensorSpec(), 0.01, exp.design_model.params.g)
    result = ControlLoop(MyCart(device), exp.controller, settings, SimClock(),
                         estimator=estimator).run()
    if silent_from is None:
        assert result.reason is None and result.status_code == kernels.ST_RUNNING
        assert abs(exp.plant.state[0]) < 0.05  # it balanced the pendulum
    else:
        assert result.reason == STALE and device.stopped is not None
        assert result.t_end == pytest.approx(1.02)


def test_a_third_party_cart_backend_runs_from_the_command_line_with_logs_and_faults(tmp_path):
    """hal=fakecart, registered with cpsmc.hal.register_cart, through the cpsmc
    command: the wall-clock loop, metrics.json with its loop object, run.mcap
    with the estimate; and a node fault on it."""
    from cpsmc.io.mcapread import read_json_topics

    script = ("import sys, fakecart, cpsmc.hal; cpsmc.hal.register_cart(fakecart.FakeCart); "
              "from cpsmc.app.cli import console_main; sys.argv = ['cpsmc', *sys.argv[1:]]; console_main()")
    env = {**os.environ, "PYTHONPATH": f"{ROOT / 'tests'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    def run(out, extra):
        proc = subprocess.run([sys.executable, "-c", script, "hal=fakecart", *AT_100HZ, "duration=2",
                               *extra, f"hydra.run.dir={out}"], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        return json.loads((out / "metrics.json").read_text())

    for name, extra, status in (("ok", [], "ok"), ("silent", ["hal/fault=sensor_silent"], "aborted")):
        out, m = once_more_after_a_stall(
            lambda attempt: (tmp_path / f"{name}{attempt}", run(tmp_path / f"{name}{attempt}", extra)),
            good=lambda r: r[1]["status"] == status, loop=lambda r: r[1]["loop"])
        assert m["status"] == status, m
        # timing is bench_hil.py's business (a VM stall may skip periods); here: it is reported
        assert m["loop"]["clock"] == "wall" and m["loop"]["cycles"] + m["loop"]["skipped_periods"] > 0
        if status == "aborted":
            assert m["abort_reason"] == STALE and m["fault"]["detected_by"] == "controller"
        else:
            topics = read_json_topics(out / "run.mcap", ["/estimate/state"])
            assert len(topics["/estimate/state"]) >= 190


# --- sessions: one cart process, several controller runs ----------------------------------
def _start_cart(channel: str, *extra):
    proc = subprocess.Popen([sys.executable, str(ROOT / "hil" / "virtual_cart.py"), "--interface", "unix_datagram",
                             "--channel", channel, "--duration", "120", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert "ready" in proc.stdout.readline()
    return proc


def _stop_cart(proc, channel: str) -> dict:
    """Stop the cart of ``_start_cart(channel)``; its counts. The named channel's
    directory goes too (a named channel outlives its cart, as a vcan interface does)."""
    from cpsmc.hal.can.unixbus import bus_root

    proc.terminate()
    try:
        out, _ = proc.communicate(timeout=20)
    finally:
        shutil.rmtree(bus_root() / channel, ignore_errors=True)
    return json.loads(out.strip().splitlines()[-1])


def test_a_sweep_of_several_jobs_against_one_cart_process_all_run(tmp_path):
    def sweep(attempt):
        channel = f"sessions-{os.getpid()}-{attempt}"
        cart = _start_cart(channel)
        try:
            proc = cli_in_process("-m", "hal=can", "hal.virtual_cart=false", "hal.can.interface=unix_datagram",
                                  f"hal.can.channel={channel}", "controller=asta", "duration=1",
                                  "seed=0,1,2", f"hydra.sweep.dir={tmp_path / f'sweep{attempt}'}", cwd=tmp_path)
        finally:
            counts = _stop_cart(cart, channel)
        assert proc.returncode == 0, proc.stderr
        metrics = [json.loads(p.read_text()) for p in sorted((tmp_path / f"sweep{attempt}").glob("*/metrics.json"))]
        return proc, [m["status"] for m in metrics], counts, metrics

    # A job the machine stalled ends on stale sensor data (the safety stop working): the sweep runs once more.
    proc, statuses, counts, _ = once_more_after_a_stall(
        sweep, good=lambda r: r[1] == ["ok", "ok", "ok"],
        loop=lambda r: next((m.get("loop") for m in r[3] if m["status"] != "ok"), None))
    assert statuses == ["ok", "ok", "ok"], proc.stdout
    assert sum(e.startswith("session") and e.endswith("opened") for e in counts["events"]) == 3
    assert sum(e.endswith("closed") for e in counts["events"]) == 3


def test_a_held_cart_refuses_a_second_controller_by_name_and_serves_the_next_after_a_killed_one(tmp_path):
    """One cart process over unix_datagram: while a controller holds it, a second
    is refused with the holder's session named and the first runs on; killed
    with SIGKILL (it never closes), the first's session times out and a new
    controller gets the cart, starting from the reset physics (x0)."""
    import signal

    from cpsmc.io.mcapread import read_json_topics
    from tests.test_cli import RUN

    channel = f"held-{os.getpid()}"
    cart = _start_cart(channel)
    base = ["hal=can", "hal.virtual_cart=false", "hal.can.interface=unix_datagram", f"hal.can.channel={channel}",
            "controller=asta"]
    first = subprocess.Popen([*RUN, *base, "duration=60", f"hydra.run.dir={tmp_path / 'first'}"], cwd=tmp_path,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "first" / "run.mcap").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # into its loop
        cli_in_process(*base, "duration=1", "hal.connect_timeout_s=0.5", f"hydra.run.dir={tmp_path / 'second'}",
                       cwd=tmp_path)
        refused = json.loads((tmp_path / "second" / "metrics.json").read_text())
        assert refused["status"] == "aborted", (refused.get("error"), refused.get("abort_reason"))
        assert refused["abort_reason"].startswith("the cart is held by another controller (session 0x"), refused
        assert first.poll() is None  # the first runs on, undisturbed
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=10)

        def third_run(attempt):
            out = tmp_path / f"third{attempt}"
            proc = cli_in_process(*base, "duration=1", f"hydra.run.dir={out}", cwd=tmp_path)
            assert proc.returncode == 0, proc.stderr
            return out, json.loads((out / "metrics.json").read_text())

        # A run the machine stalled may stop on stale data: once more, a session of its own on the same cart.
        third, m = once_more_after_a_stall(third_run, good=lambda r: r[1]["status"] == "ok",
                                           loop=lambda r: r[1].get("loop"))
    finally:
        if first.poll() is None:
            first.kill()
        counts = _stop_cart(cart, channel)
    assert m["status"] == "ok", m
    sessions = 1 + len(list(tmp_path.glob("third?")))  # the first's, and each later run's
    estimate = read_json_topics(third / "run.mcap", ["/estimate/state"])["/estimate/state"]
    # From x0 (θ = 0.1 rad; its first logged estimate is a period later, the pendulum
    # a little further over), not from where the first controller had brought it (near 0).
    assert abs(estimate[0]["theta"] - 0.1) < 0.05, estimate[0]
    events = counts["events"]
    assert sum(e.endswith("opened") for e in events) == sessions and any("timed out" in e for e in events), events
    assert events.count("physics started") == sessions, events  # reset to x0 and held until each new session's Sync
    first_ended = next(i for i, e in enumerate(events) if "timed out" in e)
    assert not any(e.endswith("closed") for e in events[:first_ended]), events  # the refused one closed nothing


def _session_cart():
    """A virtual cart on an in-process virtual bus, driven by hand (time given)."""
    import can

    from cpsmc.hal.can.cart import CanLink
    from cpsmc.hal.can.protocol import CartProtocol
    from cpsmc.hal.can.backend import make_virtual_cart

    exp = build(compose(["hal=can", "controller=asta"]))
    channel = f"sess-{os.getpid()}-{time.monotonic_ns()}"
    cart = make_virtual_cart(exp, can.Bus(interface="virtual", channel=channel), np.random.default_rng(0))
    ctrl = CanLink(can.Bus(interface="virtual", channel=channel), CartProtocol())
    return cart, ctrl


def _open(cart, ctrl, sid, now, reset=1):
    msg = ctrl.protocol.encode("Session", Command=1, SessionId=sid, ResetPhysics=reset)
    name, signals = cart.link.protocol.decode(msg)
    cart.handle(name, signals, now)
    ctrl.poll(0.1)
    return ctrl.take("SessionAck")[0]


def test_sessions_one_holder_at_a_time_and_what_releases_a_latched_stop():
    from cpsmc.hal.can.protocol import SESSION_RESULT, STOP_REASON

    cart, ctrl = _session_cart()
    cart.start(0.0)
    assert _open(cart, ctrl, 0x0A, 0.0)["Result"] == SESSION_RESULT["Accepted"]
    assert _open(cart, ctrl, 0x0B, 0.1)["Result"] == SESSION_RESULT["Busy"]      # A holds it
    cart.handle("EmergencyStop", {"Reason": STOP_REASON["StaleSensors"], "Source": 2}, 0.2)
    cart.handle("Session", {"Command": 2, "SessionId": 0x0A, "ResetPhysics": 0}, 0.3)
    ack = _open(cart, ctrl, 0x0B, 0.4)
    assert ack["Result"] == SESSION_RESULT["Accepted"] and ack["State"] == 0     # a controller's stop: released
    cart.handle("EmergencyStop", {"Reason": STOP_REASON["Operator"], "Source": 1}, 0.5)
    cart.handle("Session", {"Command": 2, "SessionId": 0x0B, "ResetPhysics": 0}, 0.6)
    assert _open(cart, ctrl, 0x0C, 0.7)["Result"] == SESSION_RESULT["OperatorStop"]  # never over the bus
    cart.tick(0.8)
    # a holder that falls silent for 1 s loses the cart
    cart.driver.release()  # the operator clears the latched stop at the cart
    assert _open(cart, ctrl, 0x0D, 1.0)["Result"] == SESSION_RESULT["Accepted"]
    cart.tick(2.1)
    assert cart.holder is None
    assert _open(cart, ctrl, 0x0E, 2.2)["Result"] == SESSION_RESULT["Accepted"]


def test_a_cart_reports_the_sensor_samples_it_saturated_in_its_heartbeat():
    """A whipping pendulum (beyond the gyro's ±16.4 rad/s): the cart sends the
    reading at the signal's limit, counts it, and its HeartbeatCart says how
    many (cart.dbc SaturatedSamples), which a controller reads off the bus."""
    import dataclasses

    cart, ctrl = _session_cart()
    cart.start(0.0)
    read = cart.sensors.read
    cart.sensors.read = lambda: (lambda enc, imu: (enc, dataclasses.replace(imu, gyro=40.0)))(*read())
    for k in range(3):
        cart.send_sensors()
    cart.send_periodic(0.0)  # the first heartbeat is due when the cart starts
    ctrl.poll(0.1)
    heard, _ = ctrl.latest["HeartbeatCart"]
    assert heard["SaturatedSamples"] == 3 == cart.link.protocol.saturated["ImuFeedback.GyroRate"]
    gyro = ctrl.latest["ImuFeedback"][0]["GyroRate"]
    assert gyro == pytest.approx(16.3835)  # sent at the limit, not wrapped
    for k in range(300):  # the count stays at the field's top once there
        cart.send_sensors()
    cart.send_periodic(cart.heartbeat_period_s)
    ctrl.poll(0.1)
    assert ctrl.latest["HeartbeatCart"][0]["SaturatedSamples"] == 255


def _reference_realistic_run(overrides):
    """The step-by-step path hal=sim hal.sensors=realistic had before the one
    loop, written out plainly: sensors → estimator → controller → plant, the
    plant stepped one physics step at a time for the sensors' history; plus
    the one difference the loop makes: its safety check on the estimate (the
    controller's view) ends a falling run at the first period start where
    |θ̂| is past the limit, if that comes before the true angle passes it."""
    from cpsmc.hal.estimator import StateEstimator
    from cpsmc.hal.sensors import SimSensors
    from cpsmc.core.metrics import MetricsAccumulator

    exp = build(compose(overrides))
    s, plant, ctrl = exp.settings, exp.plant, exp.controller
    rng = np.random.default_rng(exp.config.seed)
    spec = exp.sensor_spec
    sensors = SimSensors(plant, spec, rng, exp.design_model.params.g, realistic=True)
    estimator = StateEstimator(spec, s.Ts, exp.design_model.params.g)
    metrics = MetricsAccumulator(s.dt, s.settle_band, s.theta_limit, s.y_limit)
    status = kernels.ST_RUNNING
    while plant.k < s.n_steps and status == kernels.ST_RUNNING:
        enc, imu = sensors.read()
        x_hat = estimator.update(enc, imu).copy()
        u = ctrl.update(x_hat)
        u = kernels.saturate_and_record(u, ctrl.u_limit, ctrl.diag, metrics.acc)
        if abs(x_hat[0]) > s.theta_limit:
            status = kernels.ST_FELL
            break
        plant.actuate(u)
        for _ in range(s.n_sub):
            _, status = plant.advance(u, 1, metrics)
            sensors.record()
            if status != kernels.ST_RUNNING:
                break
    return {**exp.labels(), **metrics.summary(status, exp.u_ref)}


@pytest.mark.parametrize("overrides", [
    # The pulse at 3 s, and a second after it.
    ["hal.sensors=realistic", "controller=sta", "scenario=disturbance", "duration=4"],
    [*AT_100HZ, "hal.sensors=realistic", "plant=pymunk", "duration=2"],
    # Table 2's as-printed surface: the pendulum falls, and the estimate passes
    # π/2 at 0.270 s, 1 ms before the true angle does (the path before the one
    # loop ended it at 0.271 s, ISE 0.1624 instead of 0.1599)
    ["experiment=table2", "controller=sta", "controller.surface=as_printed", "duration=1"],
])
def test_realistic_sensors_through_the_loop_give_the_metrics_of_the_plain_path(overrides):
    through_loop = build(compose(overrides)).run().metrics
    reference = _reference_realistic_run(overrides)
    # Every metric of the plain path, exactly; the loop's run adds the
    # chattering metrics of its log (cpsmc.core.metrics), which the plain path has no log for.
    assert {k: through_loop[k] for k in reference} == reference
    assert set(through_loop) - set(reference) <= set(CHATTER_KEYS)


def test_transport_latency_delays_every_command_by_whole_periods():
    fast = build(compose([*AT_100HZ, "duration=3"])).run()
    late = build(compose([*AT_100HZ, "duration=3", "hal.latency_periods=2"])).run()
    assert late.metrics["status"] == "ok"
    assert late.metrics["ise"] > fast.metrics["ise"]
    # the force that acts on the plant is the command of two periods before
    exp = build(compose([*AT_100HZ, "hal.latency_periods=2"]))
    cart = exp.cart
    cart.activate(0.0)
    forces = []
    for k in range(4):
        cart.read(0.01 * k)
        cart.write(np.array([float(k + 1)]), 0.01 * k)
        forces.append(cart.force)
    assert forces == [0.0, 0.0, 1.0, 2.0]


def test_the_stale_sensor_limit_is_the_configured_number_of_unanswered_periods():
    m = build(compose([*AT_100HZ, "duration=2", "hal/fault=sensor_silent",
                       "hal.sensor_timeout_periods=5"])).run().metrics
    assert m["abort_reason"] == STALE
    assert m["fault"]["time_to_safe_stop_s"] == pytest.approx(0.05, abs=1e-9)


def test_a_faults_sweep_whose_runs_stop_safely_is_complete_and_a_stopped_job_is_not(tmp_path):
    from cpsmc.analysis.report import incompleteness

    safe_stop = {"status": "aborted", "abort_reason": STALE,
                 "fault": {"kind": "sensor_silent", "detected": True}}
    assert incompleteness([{"status": "ok"}, safe_stop], tmp_path) == ""
    stopped = {"status": "aborted", "abort_reason": "stopped", "fault": {"kind": "none"}}
    assert "1 of 2 jobs did not finish" in incompleteness([safe_stop, stopped], tmp_path)


def test_a_stall_before_the_first_period_is_not_a_silent_motor_driver():
    """A wall-clock run stalled at its start (a live view's start-up, a busy
    machine) skips the periods it slept through; the motor driver's silence
    counts from the first period that runs, as a CAN driver answers commands."""
    import dataclasses

    class AnswersCommands:
        """The simulated cart, its motor status only after the first command (as over CAN)."""

        def __init__(self, cart):
            self.cart, self.commanded = cart, False

        def __getattr__(self, name):
            return getattr(self.cart, name)

        def read(self, t):
            frame = self.cart.read(t)
            return frame if self.commanded else dataclasses.replace(frame, motor_status_rx=None)

        def write(self, command, t):
            self.commanded = True
            self.cart.write(command, t)

    exp = build(compose([*AT_100HZ, "duration=1"]))
    cart = AnswersCommands(SimCart(exp.plant, exp.settings))
    loop = ControlLoop(cart, exp.controller, loop_settings(exp.settings), HiccupClock(0.0, 0.08))
    result = loop.run()
    assert result.reason is None and result.status_code == kernels.ST_RUNNING, result.reason
    assert result.loop["skipped_periods"] == 8 and result.cycles == 100 - 8


def test_a_backend_refuses_its_own_settings_through_the_registry_and_says_if_its_link_has_frames(tmp_path,
                                                                                                monkeypatch):
    """No code outside the cart registry branches on a backend's name: a
    plug-in's check_config refuses before anything runs, as hal=can's does,
    and its link_faults decides whether experiment=faults sweeps frame faults."""
    import dataclasses

    from fakecart import FakeCart, FakeCartConfig

    from cpsmc.common.errors import ConfigError
    from cpsmc.config.compose import faults_for
    from cpsmc.hal import CARTS, register_cart
    from tests.conftest import cli_refusal

    CARTS.names()  # the entry points loaded first, as in any run
    monkeypatch.setattr(CARTS, "_items", dict(CARTS._items))  # this test's cart, gone after it

    @dataclasses.dataclass
    class StrictCartConfig(FakeCartConfig):
        name: str = "strictcart"

    class StrictCart(FakeCart):
        name = "strictcart"
        Config = StrictCartConfig
        link_faults = True

        @classmethod
        def check_config(cls, config, Ts):
            if Ts < 0.02:
                raise ConfigError(f"controller.Ts: must be >= 0.02 s on this cart, got {Ts!r}")

    register_cart(StrictCart)
    proc = cli_refusal("hal=strictcart", *AT_100HZ, f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr == "error: controller.Ts: must be >= 0.02 s on this cart, got 0.01\n"
    assert not (tmp_path / "run").exists()
    assert faults_for("strictcart", "none,drop_1pct,sensor_silent") == "none,drop_1pct,sensor_silent"
    assert faults_for("sim", "none,drop_1pct,sensor_silent") == "none,sensor_silent"
