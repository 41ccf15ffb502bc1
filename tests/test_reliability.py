"""Reliability: SIGKILL leaves a readable log that recovers; SIGINT/SIGTERM
finalise; hostile configs only ever give one-line errors; the CAN HAL and the
virtual cart survive malformed frames and a 90 % bus-load flood."""

import atexit
import json
import os
import random
import shutil
import signal
import subprocess
import tempfile
import threading
from pathlib import Path
import time

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from omegaconf import OmegaConf

from cpsmc.analysis.report import load_trajectory
from cpsmc.app.cli import preflight
from cpsmc.common.errors import ConfigError
from cpsmc.config.build import build
from cpsmc.config.compose import compose
from cpsmc.config.explain import one_line
from cpsmc.io.recover import recover
from cpsmc.numerics import kernels
from tests.conftest import cli_in_process, cli_refusal
from tests.test_cli import ROOT, RUN
from tests.wallclock import once_more_after_a_stall, run_hil, stalled, stopped_for


def missing_periods(periods) -> set:
    """The periods (indices) from the loop's first, period 0, up to the last
    log row that have no row (a stall at the start skips period 0 itself)."""
    return set(range(0, int(periods[-1]) + 1)) - {int(p) for p in periods}


def skipped_periods(events, last: int, Ts: float = 0.01) -> set:
    """The periods (indices, up to ``last``) that ``skipped`` events of the
    log say the loop did not run: ``n`` periods before each event's time."""
    out = set()
    for e in events:
        if e["kind"] == "skipped":
            k, n = int(round(e["t"] / Ts)), int(e["detail"].split()[0])
            out |= {p for p in range(k - n, k) if p <= last}
    return out


def _start(tmp_path, *overrides):
    """A run in a process group of its own (a signal to the group reaches its cart process too)."""
    out = tmp_path / "run"
    proc = subprocess.Popen([*RUN, *overrides, f"hydra.run.dir={out}"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    return out, proc


def _attempt_dir(tmp_path, attempt) -> Path:
    """A directory of its own for each attempt of a test that runs once more after a stall."""
    where = tmp_path / f"attempt{attempt}"
    where.mkdir()
    return where


def _last_log_time(path):
    """The last log time in ``path`` (s); 0 while the file has no header yet (a run
    creates it, then writes and flushes the header)."""
    if path.stat().st_size == 0:
        return 0.0
    _, counts = recover(path, path.with_name("probe.mcap"))
    return counts["last_log_time_s"] or 0.0


def _wait_for_log(out: Path, proc: subprocess.Popen, seconds: float, timeout: float = 60) -> None:
    """Until the run in ``out`` has ``seconds`` of log on disk, its process
    ``proc`` has ended (a stall stopped it on stale data: the log grows no
    more), or ``timeout`` s pass."""
    log, deadline = out / "run.mcap", time.time() + timeout
    while (time.time() < deadline and proc.poll() is None
           and (not log.exists() or _last_log_time(log) < seconds)):
        time.sleep(0.1)


def _stat(pid) -> list[str]:
    """The fields of /proc/PID/stat after the command's name (state, parent, ...)."""
    return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux's /proc)."""
    found = []
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            if int(_stat(entry)[1]) == pid:
                found.append(int(entry))
        except OSError:  # (gone meanwhile)
            continue
    return found


def _socket_dirs(pid: int) -> set[Path]:
    """The directories of the Unix sockets ``pid`` has bound (its bus channels)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    dirs = set()
    for line in Path("/proc/net/unix").read_text().splitlines()[1:]:
        fields = line.split()
        if len(fields) >= 8 and fields[6] in inodes and fields[7].startswith("/"):
            dirs.add(Path(fields[7]).parent)
    return dirs


def _running(pid: int) -> bool:
    """Whether ``pid`` is a live process (not gone, not a zombie nobody reaped)."""
    try:
        return _stat(pid)[0] != "Z"
    except OSError:
        return False


def test_sigkill_leaves_a_log_readable_up_to_the_last_second_and_recoverable(tmp_path):
    """What a killed run promises, on any machine: every record on disk before
    the kill is recovered, the file is readable, and every period without a
    state row is one the loop reported skipping (a stall, not lost data). The
    run's own cart process goes with it."""
    def killed(attempt):
        out, proc = _start(_attempt_dir(tmp_path, attempt), "hal=can", "controller=asta", "duration=30")
        carts = []
        try:
            _wait_for_log(out, proc, 1.0)
            time.sleep(random.Random(os.getpid()).uniform(0.5, 2.5))  # a random moment
            on_disk = _last_log_time(out / "run.mcap")  # what a reader found just before the kill
            carts = _children(proc.pid)
            channels = set().union(*map(_socket_dirs, carts))
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
            deadline = time.time() + 10
            while any(map(_running, carts)) and time.time() < deadline:
                time.sleep(0.05)
        finally:
            if proc.poll() is None:
                proc.kill()
            for pid in filter(_running, carts):
                os.kill(pid, signal.SIGKILL)
        return out, on_disk, carts, channels

    def ended_by_itself(r) -> dict:
        """The metrics of a run that ended before the kill (a stall stopped it on stale data), else {}."""
        return json.loads((r[0] / "metrics.json").read_text()) if (r[0] / "metrics.json").exists() else {}

    out, on_disk, carts, channels = once_more_after_a_stall(
        killed, good=lambda r: not ended_by_itself(r), loop=lambda r: ended_by_itself(r).get("loop"))
    log = out / "run.mcap"
    assert len(carts) == 1, carts  # the run's cart, in its own process
    assert not any(map(_running, carts)), "the cart process outlived the killed controller"
    assert len(channels) == 1 and not any(map(Path.exists, channels)), channels  # its private channel, gone
    assert on_disk >= 1.0, "the run never logged its first second"
    assert not (out / "metrics.json").exists()
    with pytest.raises(Exception):
        make_reader(open(log, "rb")).get_summary()  # really unfinalised
    fixed, counts = recover(log)
    assert counts["truncated"] and counts["attachments"] >= 2  # config.yaml and cart.dbc
    assert counts["last_log_time_s"] >= on_disk  # nothing flushed before the kill is lost
    with open(fixed, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == counts["messages"]
        times = [m.log_time for _, c, m in reader.iter_messages(topics=["/cartpole/state"])]
        events = [json.loads(m.data) for _, c, m in reader.iter_messages(topics=["/scenario/events"])]
    assert times == sorted(times) and len(times) > 100
    periods = np.array(times) / 1e7  # log times are whole 10 ms periods
    assert np.allclose(periods, np.round(periods), atol=1e-7)
    periods = np.round(periods).astype(int)
    # Every period without a row is one the loop said it skipped, and the other
    # way round (up to the last row: a skip after it has no row after it yet).
    assert missing_periods(periods) == skipped_periods(events, periods[-1])
    traj = load_trajectory(log)  # the report reads the torn file too
    assert len(traj["state.t"]) >= len(times) - 100


def test_a_killed_cart_process_is_named_silent_and_the_run_ends_with_its_metrics(tmp_path):
    """The run's own cart process killed mid-run (no report from it): the
    controller stops safely, says the cart fell silent, and metrics.json says
    the cart's process ended early."""
    def cart_killed(attempt):
        out, proc = _start(_attempt_dir(tmp_path, attempt), "hal=can", "controller=asta", "duration=30")
        try:
            _wait_for_log(out, proc, 0.5)
            if proc.poll() is None:  # (a run a stall stopped first has ended, its cart with it)
                carts = _children(proc.pid)
                assert len(carts) == 1, carts
                os.kill(carts[0], signal.SIGKILL)
            _, stderr = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
        return json.loads((out / "metrics.json").read_text()), stderr

    # A stall before the kill stops the run on stale data first (a safe stop for that reason): once more.
    metrics, stderr = once_more_after_a_stall(
        cart_killed, good=lambda r: stopped_for(r[0], "cart silent: "),
        loop=lambda r: r[0].get("loop"))
    assert metrics["status"] == "aborted" and metrics["abort_reason"].startswith("cart silent: "), metrics
    assert metrics["cart"]["crash"].startswith("the cart's process gave no report"), metrics["cart"]
    assert metrics["cart"]["crash"].endswith("exit code -9)") and metrics["cart"]["rejected_frames"] is None
    assert "Traceback" not in stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sigint_and_sigterm_finalise_the_log_and_write_aborted_metrics(tmp_path, sig):
    """The signal goes to the run's process group, as a terminal's Ctrl-C, ``timeout`` or a CI's
    cancellation sends it: the controller stops the run safely, and then its cart, which reports."""
    def signalled(attempt):
        out, proc = _start(_attempt_dir(tmp_path, attempt), "hal=can", "controller=lqr", "duration=30")
        try:
            _wait_for_log(out, proc, 0.6)  # 60 periods on disk
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:  # a run a stall stopped first has ended, its cart with it
                pass
            proc.wait(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
        return out, json.loads((out / "metrics.json").read_text())

    # A stall before the signal stops the run on stale data first (a safe stop for that reason): once more.
    out, metrics = once_more_after_a_stall(
        signalled, good=lambda r: stopped_for(r[1], "signal"),
        loop=lambda r: r[1].get("loop"))
    assert metrics["status"] == "aborted" and metrics["abort_reason"].startswith("signal")
    assert "crash" not in metrics["cart"] and metrics["cart"]["events"][-1].endswith("closed"), metrics["cart"]
    with open(out / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count > 50


# --- hostile configs -----------------------------------------------------------------------
KEYS = ["plant.m", "plant.M", "plant.l", "plant.g", "plant.dt", "plant.model", "plant.b_cart",
        "controller.Ts", "controller.c", "controller.poles", "controller.h", "controller.lam",
        "controller.surface", "controller.u_limit", "controller.adaptation", "scenario.factor",
        "scenario.start_s", "duration", "seed", "x0", "engine", "log.rate_hz", "metrics.theta_limit",
        "hal.sensors", "hal.sensor.cpr", "plant.wheel_radius", "plant.ground_friction",
        "plant.motor.V_max", "+plant.typo", "montecarlo.n"]
GROUPS = ["plant=ode", "plant=pymunk", "controller=fosmc", "controller=sta", "controller=lqr",
          "scenario=uncertainty", "scenario=disturbance", "hal=sim", "controller=nope", "plant=",
          "experiment=table1", "hal/fault=drop_5pct"]
VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10**6, 10**6).map(str),
    st.sampled_from(["paper", "upright", "null", "[]", "[1,2]", "[1,2,3]", "[a,b,c]", "'x'", "-0",
                     "1e-300", "1e300", "inf", "-inf", "nan", "true", "{a: 1}", "auto", "loop", "'-3+12j'"]),
    st.text(alphabet="abc019.-+[]{},=:' ", max_size=12),
)
OVERRIDE = st.one_of(st.tuples(st.sampled_from(KEYS), VALUES).map(lambda kv: f"{kv[0]}={kv[1]}"),
                     st.sampled_from(GROUPS))


# 100 examples a run (each composes with Hydra and builds): the launcher-level test
# below shares the CI budget; failures found are kept in hypothesis's example
# database and replayed first on that machine.
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(OVERRIDE, min_size=1, max_size=4))
def test_random_overrides_give_a_run_or_a_one_line_error(overrides):
    try:
        base, _, _ = preflight(overrides, multirun=False)
    except Exception as exc:  # what the CLI prints instead of a traceback
        message = one_line(exc)
        assert message and "\n" not in message and "Traceback" not in message
        return
    # Accepted: it must also run (briefly) without an exception. The preflight's
    # composition is the run's, with a short duration unless one was given.
    cfg = OmegaConf.masked_copy(base, [key for key in base if key != "hydra"])
    if not any(o.startswith("duration=") for o in overrides):
        cfg.duration = 0.05
    try:
        exp = build(cfg)
    except ConfigError as exc:  # the test's own 0.05 s may not be a whole number of the config's periods
        assert str(exc).startswith("duration: must be"), exc
        return
    if exp.config.hal.name == "sim" and exp.config.montecarlo is None and exp.settings.duration_s <= 1:
        exp.run()


# Launcher-level options (--config-dir, --config-name, hydra.searchpath, logging configs)
# and Monte Carlo distributions: the preflight composes what Hydra will, so a foreign
# target or factory anywhere, or a bad value, is one line, and nothing else passes.
HOSTILE_DIR = Path(tempfile.mkdtemp(prefix="cpsmc-hostile-"))
atexit.register(shutil.rmtree, HOSTILE_DIR, ignore_errors=True)  # (made at import, for the strategies below)
(HOSTILE_DIR / "hydra" / "job_logging").mkdir(parents=True)
(HOSTILE_DIR / "evil.yaml").write_text(
    "defaults: [config, _self_]\nhydra: {callbacks: {e: {_target_: os.makedirs, _args_: [pwned]}}}\n")
(HOSTILE_DIR / "neg.yaml").write_text("defaults: [config, _self_]\nplant: {m: -1}\n")
(HOSTILE_DIR / "fine.yaml").write_text("defaults: [config, _self_]\nduration: 0.1\n")
(HOSTILE_DIR / "hydra" / "job_logging" / "bad.yaml").write_text(
    "version: 1\nhandlers:\n  x:\n    (): os.makedirs\n    name: pwned\nroot: {handlers: [x]}\n")
(HOSTILE_DIR / "hydra" / "job_logging" / "klass.yaml").write_text(
    "version: 1\nhandlers:\n  x:\n    class: subprocess.Popen\nroot: {handlers: [x]}\n")
FLAGS = st.fixed_dictionaries({}, optional={
    "config_dir": st.sampled_from([str(HOSTILE_DIR), "/nonexistent/cpsmc", str(HOSTILE_DIR / "hydra")]),
    "config_name": st.sampled_from(["evil", "neg", "fine", "config", "nosuch"]),
})
LAUNCHER = st.sampled_from([f"hydra.searchpath=[file://{HOSTILE_DIR}]", "hydra/job_logging=bad",
                            "hydra/job_logging=klass", "hydra/job_logging=disabled", "experiment=montecarlo"])
MC_KEYS = ["montecarlo.theta0.a", "montecarlo.theta0.b", "montecarlo.disturbance_N.a", "montecarlo.M_factor.a",
           "montecarlo.disturbance_start_s", "montecarlo.disturbance_duration_s", "montecarlo.n"]
MC = st.tuples(st.sampled_from(MC_KEYS), VALUES).map(lambda kv: f"{kv[0]}={kv[1]}")


# 40 examples a run (each composes with Hydra): the CI budget; failures found are
# kept in hypothesis's example database and replayed first on that machine.
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(FLAGS, st.lists(st.one_of(LAUNCHER, MC, OVERRIDE), min_size=1, max_size=4))
def test_launcher_options_and_distributions_give_a_run_or_a_one_line_error(flags, overrides):
    try:
        base, _, _ = preflight(overrides, multirun=False, flags=flags)
    except Exception as exc:
        message = one_line(exc)
        assert message and "\n" not in message and "Traceback" not in message
        return
    # Accepted: nothing foreign is left for Hydra or logging to call.
    text = str(OmegaConf.to_container(base, resolve=False))
    assert "os.makedirs" not in text and "subprocess" not in text
    assert not Path("pwned").exists()


def test_a_few_hostile_command_lines_end_in_one_line_and_exit_2(tmp_path):
    cases = (["plant.m=nan"], ["controller.c=[a,b,c]"], ["x0=[1,2]"], ["plant.dt=1e-300"],
             ["hal.sensor.cpr=-3"], ["+plant.motor.typo=1", "plant=pymunk"])
    for i, overrides in enumerate(cases):
        args = [*overrides, f"hydra.run.dir={tmp_path / 'x'}"]
        if i < 2:  # the real command, as a user types it
            proc = subprocess.run([*RUN, *args], cwd=tmp_path, capture_output=True, text=True, timeout=60)
        else:  # the same entry point in this process (tests/conftest.py: cli_refusal)
            proc = cli_refusal(*args, cwd=tmp_path)
        assert proc.returncode == 2, (overrides, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert not (tmp_path / "x").exists()


# --- malformed frames and a flood ----------------------------------------------------------
def test_hil_survives_malformed_frames_and_a_90_percent_bus_load_flood():
    channel = f"flood{os.getpid()}"
    flooder = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    sent = {"n": 0}
    rng = random.Random(1)

    def one_frame():
        kind = rng.random()
        if kind < 0.8:    # foreign traffic
            return can.Message(arbitration_id=rng.choice([0x200, 0x321, 0x7FF, 0x050]),
                               data=bytes(rng.randrange(256) for _ in range(8)), is_extended_id=False)
        if kind < 0.9:    # our ids, wrong length
            return can.Message(arbitration_id=rng.choice([0x100, 0x120, 0x130]), data=bytes(3),
                               is_extended_id=False)
        # our ids, garbage payload (bad CRC)
        msg = can.Message(arbitration_id=rng.choice([0x100, 0x101, 0x120, 0x130]),
                          data=bytes(rng.randrange(256) for _ in range(8)), is_extended_id=False)
        return msg

    def flood():
        # 90 % of 500 kbit/s with 8-byte frames (~125 bits each): ~3600 frames/s,
        # sent as a burst of 18 every 5 ms as a busy bus delivers them.
        burst = [one_frame() for _ in range(360)]
        t = time.perf_counter()
        i = 0
        while not stop.is_set():
            for _ in range(18):
                flooder.send(burst[i % len(burst)])
                i += 1
            sent["n"] = i
            t += 0.005
            delay = t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)

    def flooded_run():
        stop.clear()
        sent["n"] = 0
        thread = threading.Thread(target=flood, daemon=True)
        thread.start()
        try:
            # The cart as a thread of this process, on python-can's virtual bus: the flood shares that bus.
            return run_hil(build(compose(["hal=can", "controller=asta", "duration=3",
                                          f"hal.can.channel={channel}", "hal.virtual_cart_process=false"])))
        finally:
            stop.set()
            thread.join(timeout=5)

    def flood_ran() -> bool:
        return sent["n"] > 2500 * 3 * 0.8  # the flood really ran (>= ~2000 frames/s)

    def counted(counts) -> bool:
        return counts["unknown_id"] > 1000 and counts["bad_length"] > 50 and counts["bad_crc"] > 50

    def survived(r) -> bool:
        metrics, loop, cart = r
        # every period ran or was skipped after a late wake-up (reported); how late the
        # periods were is the machine's figure, benchmarks/bench_hil.py's business
        return (flood_ran() and metrics["status"] == "ok" and loop["cycles"] + loop["skipped_periods"] == 300
                and counted(loop["frames_rejected"]) and counted(cart.rejected))

    try:
        # A flood thread that fell this far behind its own schedule (it sends late
        # bursts back to back) measured a machine that starved it, as does the cart's
        # physics falling behind: once more, with the same assertions. (Late readings
        # are not a stall here: surviving the flood is what is tested.)
        metrics, loop, cart = once_more_after_a_stall(
            lambda attempt: flooded_run(), good=survived,
            loop=lambda r: r[1], starved=lambda r: not flood_ran() or bool(r[2].overruns))
    finally:
        flooder.shutdown()
    assert flood_ran(), sent
    assert metrics["status"] == "ok", (metrics.get("abort_reason"), loop)
    assert loop["cycles"] + loop["skipped_periods"] == 300, loop
    for counts in (loop["frames_rejected"], cart.rejected):
        assert counted(counts), counts


def _faults_sweep(tmp_path, sweep):
    """The faults sweep into ``sweep``: {fault: its faults.csv row, with the
    job's ``loop`` object of metrics.json under "_loop"}."""
    import csv
    # Each fault from 0.5 s on (1 s in conf/hal/fault/): a second of it shows a run riding one out.
    proc = cli_in_process("-m", "experiment=faults", "duration=1.5", "hal.fault.start_s=0.5",
                          "hal/fault=none,drop_5pct,latency_5ms,corrupt_5pct,sensor_silent,motor_dead,controller_dead",
                          f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = {r["fault"]: r for r in csv.DictReader(open(sweep / "faults.csv"))}
    for row in rows.values():
        job = next(sweep.glob(f"*_{row['fault']}*/metrics.json"))  # (each fault's name is unique in this sweep)
        row["_loop"] = json.loads(job.read_text())["loop"]
    return rows


RIDDEN = ("none", "drop", "latency", "corrupt")   # ASTA rides these out
# The lower bound of motor_dead is its 50 ms limit less two periods: MotorStatus is the
# driver's reply to a period's command, which arrives after that period's read, so the
# last status heard before the fault can answer the command of two periods before it.
STOPS = (("sensor_silent", "controller", 0.02, 0.05), ("motor_dead", "controller", 0.03, 0.08),
         ("controller_dead", "cart", 0.04, 0.07))


def _late(row) -> float:
    """How late the machine woke that run's loop at worst (s): measured by the run itself."""
    return float(row["_loop"].get("jitter_max_s") or 0.0)


def _unexpected(rows) -> list[str]:
    """The faults whose row is not what the test expects."""
    bad = [k for k in RIDDEN if rows[k]["stayed_up"] != "True"]
    for kind, by, low, limit in STOPS:
        r = rows[kind]
        if not (r["detected"] == "True" and r["detected_by"] == by
                and low <= float(r["time_to_safe_stop_s"] or 0) <= limit + _late(r)):
            bad.append(kind)
    return bad


def test_faults_sweep_rides_out_loss_and_latency_and_stops_safely_otherwise(tmp_path):
    def sweep(attempt):
        rows = _faults_sweep(tmp_path, tmp_path / f"sweep{attempt}")
        return rows, _unexpected(rows)

    # A stall can make a run's data stale before its fault is even injected: that
    # run says nothing about the fault handling, and the sweep runs once more.
    rows, bad = sweep(0)
    if bad and all(stalled(rows[k]["_loop"]) for k in bad):
        rows, bad = sweep(1)
    sweep_dir = tmp_path / ("sweep1" if (tmp_path / "sweep1").exists() else "sweep0")
    for kind in RIDDEN:
        assert rows[kind]["stayed_up"] == "True", rows[kind]
    assert int(rows["corrupt"]["frames_rejected"]) > 0   # every corrupted frame caught by the CRC
    # From the fault to motors off: the staleness limit (2 periods = 20 ms) plus at most
    # one period until the next period start plus the Sync retry wait (8 ms) for the
    # sensors; 5 periods of MotorStatus silence, at least 50 ms, plus a period; the
    # cart's 50 ms watchdog plus its 1 ms tick. None can be detected sooner than its
    # limit allows, counting the up to one period by which the last good frame may
    # precede the fault (the lower bounds: 20 ms for stale sensors, 40 ms for the cart's
    # watchdog, 30 ms for the motor status, see STOPS; a fault timed from the wrong start,
    # as node faults once were, came out at 18 ms). The upper bounds hold on a quiet machine; a loop woken late reaches its
    # decision that much later, so each run's own worst lateness is added to its bound.
    for kind, by, low, limit in STOPS:
        r = rows[kind]
        assert r["detected"] == "True" and r["detected_by"] == by, r
        assert low <= float(r["time_to_safe_stop_s"]) <= limit + _late(r), (r, bad)
    assert all(r["log_complete"] == "True" for r in rows.values())
    assert "| drop | 5 % | yes |" in (sweep_dir / "faults.md").read_text()


def test_a_config_cannot_instantiate_outside_the_projects_targets(tmp_path):
    for i, target in enumerate(("builtins.print", "subprocess.run", "os.system")):
        args = [f"+hydra.callbacks.x._target_={target}", f"hydra.run.dir={tmp_path / 'x'}"]
        if i == 0:  # the real command once, as a user types it
            proc = subprocess.run([*RUN, *args], cwd=tmp_path, capture_output=True, text=True, timeout=60)
        else:
            proc = cli_refusal(*args, cwd=tmp_path)
        assert proc.returncode == 2 and "is not a target cpsmc instantiates" in proc.stderr, proc.stderr
        assert not (tmp_path / "x").exists()


# --- round two (issue 17): classes of fault, each with a test that the old code fails ----------
@pytest.mark.parametrize("overrides,expected", [
    # A run that cannot simulate one control period, or not a whole number of them.
    (["controller.Ts=100"], "duration: must be at least one control period"),
    (["duration=0.00004"], "duration: must be at least one control period"),
    (["controller.Ts=3e-3"], "duration: must be a whole number of control periods"),
    # Bad inputs that passed the preflight.
    (["engine=fused", "plant=pymunk"], "engine: fused is not possible here"),
    (["engine=fused", "hal.sensors=realistic"], "engine: fused is not possible here"),
    (["seed=-1"], "seed: must be an integer"),
    (["controller.poles=[0,-1,-2]"], "controller.c: surface"),  # a zero pole computes as -2e-14
    (["experiment=montecarlo", "montecarlo.theta0.a=nan"], "montecarlo.theta0.a: must be a finite number"),
    (["experiment=montecarlo", "montecarlo.disturbance_N.a=inf"], "montecarlo.disturbance_N.a: must be"),
    (["experiment=montecarlo", "montecarlo.disturbance_start_s=-5"], "montecarlo.disturbance_start_s: must be"),
    (["experiment=montecarlo", "montecarlo.disturbance_duration_s=nan"],
     "montecarlo.disturbance_duration_s: must be"),
    (["hal=can", "hal.can.interface=unix_datagram", "hal.virtual_cart=false", "hal.can.channel=../../etc/x"],
     "hal.can.channel: channel '../../etc/x' must be an absolute directory or a name"),
])
def test_inputs_the_first_preflight_let_through_are_refused_in_one_line(tmp_path, overrides, expected):
    proc = cli_refusal(*overrides, f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.startswith(f"error: {expected}"), proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "run").exists()


def test_a_file_that_is_not_the_cart_dbc_is_refused(tmp_path):
    garbage = tmp_path / "x.dbc"
    garbage.write_text("not a database\n")
    other = tmp_path / "other.dbc"  # a real DBC, but not the cart's protocol
    other.write_text('VERSION ""\n\nBU_: A\n\nBO_ 16 Sync: 8 A\n SG_ PeriodUs : 0|32@1+ (1,0) [0|0] "" A\n')
    for path, expected in ((garbage, "is not a CAN database"), (other, "message Sync lacks signals")):
        proc = cli_refusal("hal=can", f"hal.dbc={path}", f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
        assert proc.returncode == 2 and expected in proc.stderr, proc.stderr


def test_a_segment_longer_than_the_run_allocates_one_run_not_terabytes():
    exp = build(compose(["log.segment_s=1e9", "duration=0.5"]))
    assert exp.settings.segment_steps <= exp.settings.n_steps + exp.settings.log_every
    assert exp.run().metrics["status"] == "ok"


def test_a_signal_after_the_run_ended_leaves_its_status_and_says_so():
    from cpsmc.app.runner import note_signal

    stopped = {"status": "aborted", "abort_reason": "stopped"}
    note_signal(stopped, "SIGTERM")
    assert stopped == {"status": "aborted", "abort_reason": "signal SIGTERM"}
    finished = {"status": "ok"}  # the signal came during teardown (the old code: ok + abort_reason)
    note_signal(finished, "SIGTERM")
    assert finished == {"status": "ok", "signal_after_run": "SIGTERM"}
    fell = {"status": "fell", "abort_reason": None}
    note_signal(fell, "SIGINT")
    assert fell["status"] == "fell" and fell["abort_reason"] is None


def test_an_ascii_or_full_stdout_does_not_turn_a_finished_run_into_a_traceback(tmp_path):
    env = {**os.environ, "PYTHONIOENCODING": "ascii"}
    proc = subprocess.run([*RUN, "duration=0.2", f"hydra.run.dir={tmp_path / 'a'}"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "N\\xb2s" in proc.stdout and "Traceback" not in proc.stderr, proc.stderr
    with open("/dev/full", "w") as full:
        proc = subprocess.run([*RUN, "duration=0.2", f"hydra.run.dir={tmp_path / 'b'}"], cwd=tmp_path,
                              stdout=full, stderr=subprocess.PIPE, text=True, timeout=120)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert json.loads((tmp_path / "b" / "metrics.json").read_text())["status"] == "ok"


def test_ctrl_c_during_bring_up_does_not_wait_out_the_connect_timeout():
    exp = build(compose(["hal=can", "hal.virtual_cart=false", "hal.can.channel=nobody_here",
                         "hal.connect_timeout_s=30", "duration=1"]))
    stop_at = time.monotonic() + 0.3
    t = time.monotonic()
    metrics, loop, _ = run_hil(exp, stop=lambda: time.monotonic() > stop_at)
    assert time.monotonic() - t < 5 and metrics["abort_reason"] == "stopped"


def test_virtual_cart_refuses_a_duration_that_is_not_a_positive_number(capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("virtual_cart_cli", ROOT / "hil" / "virtual_cart.py")
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    for bad in ("-1", "nan", "inf", "soon"):
        with pytest.raises(SystemExit) as exit_:
            cli.main(["--duration", bad])
        assert exit_.value.code == 2 and "--duration" in capsys.readouterr().err


def test_an_output_directory_that_cannot_be_created_is_refused_before_anything_runs(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("")
    for where, expected in (("/proc/cpsmc-x", "cannot create or write /proc/cpsmc-x"),
                            (str(afile), "exists and is not a directory")):
        proc = cli_refusal("duration=0.5", f"hydra.run.dir={where}", cwd=tmp_path)
        assert proc.returncode == 2 and proc.stderr.startswith("error: hydra.run.dir: "), proc.stderr
        assert expected in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1


def test_long_overrides_get_a_directory_name_within_the_file_system_limit(tmp_path):
    from cpsmc.io.rundir import NAME_MAX, fit_name

    long = "19-00-00_" + ",".join(f"plant.m=0.25{'0' * 40}{i}" for i in range(8))
    fitted = fit_name(f"outputs/2026-12-15/{long}")
    last = fitted.rsplit("/", 1)[1]
    assert len(last.encode()) <= NAME_MAX and last != long
    assert fit_name(f"outputs/x/{long}") != fit_name(f"outputs/x/{long[:-1]}9")  # the hash tells them apart
    # As a user runs it: eight long numeric overrides, the default directory.
    args = [f"{k}={v}{'0' * 30}1" for k, v in (("plant.m", "0.25"), ("plant.M", "1.0"), ("plant.l", "0.45"),
                                             ("plant.g", "9.8"), ("plant.b_cart", "0.0"), ("plant.b_pivot", "0.0"),
                                             ("controller.alpha0", "0.522"), ("controller.mu0", "0.15"))]
    proc = cli_in_process("duration=0.2", *args, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    runs = list((tmp_path / "outputs").glob("*/*/metrics.json"))
    assert len(runs) == 1 and len(runs[0].parent.name.encode()) <= NAME_MAX


def test_an_output_directory_through_a_symlink_loop_is_one_line_and_nothing_written(tmp_path):
    (tmp_path / "a").symlink_to("b")
    (tmp_path / "b").symlink_to("a")
    # A single run's directory is claimed before Hydra starts; a sweep's by cpsmc's sweeper, in Hydra.
    for key, args, cli in (("hydra.run.dir", ["duration=0.1"], cli_refusal),
                           ("hydra.sweep.dir", ["-m", "controller=sta,asta", "duration=0.1"], cli_in_process)):
        proc = cli(*args, f"{key}=a/x", cwd=tmp_path)
        assert proc.returncode == 2 and proc.stderr.strip() == \
            f"error: {key}: cannot create or write a/x (Too many levels of symbolic links)", proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b"]


def test_two_runs_into_one_directory_the_second_is_refused_and_a_finished_run_is_kept(tmp_path):
    def attempt(number):
        out, proc = _start(_attempt_dir(tmp_path, number), "hal=can", "controller=lqr", "duration=1.5")
        deadline = time.time() + 60
        while time.time() < deadline and not (out / "run.mcap").exists():
            time.sleep(0.05)
        second = cli_refusal("duration=0.5", f"hydra.run.dir={out}", cwd=tmp_path)
        assert second.returncode == 2 and "another run is writing into" in second.stderr, second.stderr
        assert proc.wait(timeout=60) == 0
        return out, json.loads((out / "metrics.json").read_text())

    # A run the machine stalled may stop on stale data (a finished run all the same): once more.
    out, first = once_more_after_a_stall(attempt, good=lambda r: r[1]["status"] == "ok",
                                         loop=lambda r: r[1].get("loop"))
    assert first["controller"] == "lqr" and first["status"] == "ok", first.get("abort_reason")
    again = cli_refusal("duration=0.5", f"hydra.run.dir={out}", cwd=tmp_path)
    assert again.returncode == 2 and "already holds a finished run" in again.stderr, again.stderr
    assert json.loads((out / "metrics.json").read_text()) == first


def test_a_full_disk_ends_the_run_with_status_error_one_line_and_metrics(tmp_path):
    import resource

    def small_files():  # ulimit -f 200: no file may grow past 200 KiB
        resource.setrlimit(resource.RLIMIT_FSIZE, (200 * 1024, 200 * 1024))

    out = tmp_path / "run"
    proc = subprocess.run([*RUN, "duration=60", "log.max_rate_hz=10000", f"hydra.run.dir={out}"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300, preexec_fn=small_files)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: log: ") and "File too large" in lines[0], lines
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "error" and "File too large" in metrics["error"]


def test_a_sweep_whose_every_job_failed_exits_1_with_its_table(tmp_path):
    """A sweep goes on past a failed job (its row says why); one whose every
    job failed computed nothing, and the command says so and exits 1."""
    import resource

    def small_files():  # ulimit -f 200: every job's log outgrows it
        resource.setrlimit(resource.RLIMIT_FSIZE, (200 * 1024, 200 * 1024))

    sweep = tmp_path / "sweep"
    proc = subprocess.run([*RUN, "-m", "seed=1,2", "duration=60", "log.max_rate_hz=10000",
                           f"hydra.sweep.dir={sweep}"], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          preexec_fn=small_files)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "sweep: all 2 jobs failed" in proc.stderr, proc.stderr
    statuses = [json.loads(p.read_text())["status"] for p in sweep.glob("*/metrics.json")]
    assert statuses == ["error", "error"]
    assert "| error" in (sweep / "table.md").read_text()  # the report of what happened is there


def test_a_monte_carlo_sweep_whose_every_shard_failed_exits_1(tmp_path, monkeypatch):
    """Shards that fail at run time leave no metrics (they are 'crashed' in the
    report): no result at all is a failed command, as with errors."""
    import cpsmc.studies.montecarlo as montecarlo

    def fails(*args, **kwargs):
        raise ConfigError("montecarlo.theta0: fails at run time")

    monkeypatch.setattr(montecarlo, "run_montecarlo", fails)
    proc = cli_in_process("-m", "experiment=montecarlo", "montecarlo.n=20", "montecarlo.shards=2",
                          f"hydra.sweep.dir={tmp_path / 'mc'}", cwd=tmp_path)
    assert proc.returncode == 1 and "sweep: all 2 jobs failed" in proc.stderr, proc.stderr


def test_a_sweep_whose_report_cannot_be_written_exits_1_and_says_how_to_rerun_it(tmp_path, monkeypatch):
    from cpsmc.analysis import report as report_module

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(report_module, "write_tables", full_disk)
    sweep = tmp_path / "sweep"
    proc = cli_in_process("-m", "controller=sta,asta", "duration=0.2", f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert proc.returncode == 1, proc.stderr
    line = next(line for line in proc.stderr.splitlines() if line.startswith("report:"))
    assert "No space left on device" in line and f"python -m cpsmc.report {sweep}" in line
    assert len(list(sweep.glob("*/metrics.json"))) == 2  # the jobs' results stay
    ok = cli_in_process("controller=sta", "duration=0.2", f"hydra.run.dir={tmp_path / 'next'}", cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr  # the failure was that command's, not the process's


def test_at_most_one_segment_waits_for_the_disk_at_any_log_rate(tmp_path, monkeypatch):
    """A crash loses the segment being computed and the one being written: the
    recorder must never accept a segment while another is still unwritten."""
    from cpsmc.io import recorder as rec
    written = []
    real = rec.RunRecorder._write_segment

    def slow_disk(self, rows):
        time.sleep(0.05)
        real(self, rows)
        written.append(len(rows))

    monkeypatch.setattr(rec.RunRecorder, "_write_segment", slow_disk)
    r = rec.RunRecorder(tmp_path / "run.mcap", "x: 1\n", [], 0)
    outstanding = []
    for i in range(6):
        rows = np.zeros((100, kernels.N_LOG))
        rows[:, kernels.L_T] = i + np.arange(100) * 0.01
        r.write_rows(rows)  # returns once it is queued
        outstanding.append(i + 1 - len(written))
    r.close({"status": "ok"})
    assert max(outstanding) <= rec.OUTSTANDING_SEGMENTS, outstanding
    assert len(written) == 6
    # ... and the loops hand a segment over every segment_s / 2, so the two lost are one segment_s.
    exp = build(compose(["log.segment_s=1.0", "log.max_rate_hz=10000"]))
    s = exp.settings
    assert s.segment_steps * s.dt == pytest.approx(0.5)


def test_configs_from_another_directory_are_checked_as_hydra_will_run_them(tmp_path):
    ev = tmp_path / "ev"
    (ev / "hydra" / "job_logging").mkdir(parents=True)
    (ev / "evil.yaml").write_text(
        "defaults: [config, _self_]\nhydra: {callbacks: {e: {_target_: os.makedirs, _args_: [pwned]}}}\n")
    (ev / "neg.yaml").write_text("defaults: [config, _self_]\nplant: {m: -1}\n")
    (ev / "hydra" / "job_logging" / "bad.yaml").write_text(
        "version: 1\nhandlers:\n  x:\n    (): os.makedirs\n    name: pwned\nroot: {handlers: [x]}\n")
    cases = (
        (["--config-dir", str(ev), "--config-name", "evil"], "hydra.callbacks.e._target_: 'os.makedirs'"),
        (["-cd", str(ev), "-cn", "neg"], "plant.m: must be a finite number > 0"),
        ([f"--config-dir={ev}", "hydra/job_logging=bad"], "hydra.job_logging.handlers.x.(): 'os.makedirs'"),
        (["--config-name", "nosuch"], "Cannot find primary config 'nosuch'"),
        (["--cfg", "job", "--resolve", "controller.Ts=abc"], "controller.Ts:"),
    )
    for i, (args, expected) in enumerate(cases):
        if i == 0:  # the real command once, as the probe typed it
            proc = subprocess.run([*RUN, *args], cwd=tmp_path, capture_output=True, text=True, timeout=120)
        else:
            proc = cli_refusal(*args, cwd=tmp_path)
        assert proc.returncode == 2 and expected in proc.stderr, (args, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ev"]  # no pwned, no outputs/


def test_valid_hydra_sweeps_are_accepted(tmp_path):
    from cpsmc.app.cli import preflight
    from cpsmc.controllers import CONTROLLERS

    _, multirun, _ = preflight(["controller=glob(*)"], multirun=True)
    assert multirun
    _, multirun, _ = preflight(["hydra.mode=MULTIRUN", "controller=fosmc,sta"], multirun=False)
    assert multirun  # hydra.mode=MULTIRUN makes it a sweep without -m
    assert len(CONTROLLERS.names()) >= 6


def _wait_for(path: Path, timeout: float = 60.0) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline and not path.exists():
        time.sleep(0.05)
    assert path.exists(), f"{path} never appeared"


def test_a_signal_stops_the_whole_sweep_and_the_report_says_so(tmp_path):
    sweep = tmp_path / "sweep"
    proc = subprocess.Popen([*RUN, "-m", "controller=fosmc,sta,asta", "duration=1500",
                             f"hydra.sweep.dir={sweep}"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(sweep / "0_controller=fosmc,duration=1500" / "run.mcap")
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err and "stopped by SIGTERM" in err
    jobs = [json.loads(p.read_text()) for p in sorted(sweep.glob("*/metrics.json"))]
    assert len(jobs) == 3 and all(j["status"] == "aborted" for j in jobs)
    assert jobs[0]["abort_reason"] == "signal SIGTERM"  # the running job, finalised
    assert all(j["abort_reason"].startswith("not started") for j in jobs[1:])  # no new job started
    assert not (sweep / "1_controller=sta,duration=1500" / "run.mcap").exists()
    table = (sweep / "table.md").read_text()
    assert "**Incomplete:** the sweep was stopped by SIGTERM" in table
    with open(sweep / "0_controller=fosmc,duration=1500" / "run.mcap", "rb") as f:
        assert make_reader(f).get_summary() is not None  # the log was finalised


@pytest.mark.parametrize("sig", [signal.SIGINT])  # SIGTERM takes the same path (the sweep test sends it)
def test_a_signal_stops_monte_carlo_with_its_partial_results(tmp_path, sig):
    out = tmp_path / "mc"
    proc = subprocess.Popen([*RUN, "experiment=montecarlo", "montecarlo.n=20000", "duration=2",
                             f"hydra.run.dir={out}"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    watchdog = threading.Timer(240, proc.kill)  # the read below blocks: bounded by this
    watchdog.start()
    try:
        seen = ""  # into the draws: the first progress line (one per batch of draws) is out
        while "/20000 draws" not in seen:  # (a warning may name the draws before any ran)
            char = proc.stderr.read(1)
            if not char:
                break
            seen += char
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        err = seen + err
    finally:
        watchdog.cancel()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + sig, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "aborted" and metrics["incomplete"] is True
    assert 0 < metrics["montecarlo"][0]["n"] < 20000
    assert "Incomplete: stopped by a signal" in (out / "summary.md").read_text()


def test_a_sweep_composes_each_job_once_and_writes_what_plain_hydra_writes(tmp_path, monkeypatch):
    """cpsmc's sweeper and launcher (hydra_plugins/cpsmc_sweeper, the default of
    -m) against Hydra's basic sweeper and launcher over the same jobs: every
    job's .hydra/config.yaml and overrides.yaml, multirun.yaml's task part and
    table.csv are the same; hydra.yaml differs only where it names the
    sweeper, the launcher and the sweep directory. And the jobs that choose
    the same groups share one composition (Hydra's basic sweep composes each
    job twice: once to validate the batch)."""
    from hydra.core.config_loader import ConfigLoader
    from hydra._internal.config_loader_impl import ConfigLoaderImpl

    calls = []
    original = ConfigLoaderImpl.load_sweep_config
    monkeypatch.setattr(ConfigLoaderImpl, "load_sweep_config",  # the test counts; the code patches nothing
                        lambda self, master_config, sweep_overrides: calls.append(sweep_overrides) or
                        original(self, master_config, sweep_overrides))
    assert issubclass(ConfigLoaderImpl, ConfigLoader)
    args = ["-m", "controller=fosmc,sta", "scenario=disturbance", "duration=0.2,0.3"]
    written = {}
    for name, extra in (("cpsmc", []), ("basic", ["hydra/sweeper=basic", "hydra/launcher=basic"])):
        calls.clear()
        sweep = tmp_path / name
        proc = cli_in_process(*args, *extra, f"hydra.sweep.dir={sweep}", cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        written[name] = {str(p.relative_to(sweep)): p.read_text() for p in sorted(sweep.rglob("*"))
                         if p.suffix in (".yaml", ".csv") and p.name != "hydra.yaml"}
        written[name]["multirun.yaml"] = OmegaConf.to_yaml(OmegaConf.masked_copy(
            OmegaConf.load(sweep / "multirun.yaml"), [k for k in ("plant", "controller", "scenario", "duration")]))
        hydra_yaml = OmegaConf.load(next(sweep.glob("0_*/.hydra/hydra.yaml")))
        for key in ("sweep", "sweeper", "launcher", "overrides", "runtime"):
            hydra_yaml.hydra.pop(key)
        written[name]["hydra.yaml"] = OmegaConf.to_yaml(hydra_yaml)
        written[name]["compositions"] = len(calls)
    assert len([k for k in written["cpsmc"] if k.endswith(".yaml")]) == 1 + 4 * 2 + 1
    assert written["cpsmc"]["compositions"] == 2 and written["basic"]["compositions"] == 8
    written["basic"]["compositions"] = 2
    assert written["cpsmc"] == written["basic"]


def test_a_bad_job_of_a_sweep_is_refused_before_any_job_runs(tmp_path):
    """The sweeper composes and builds every job first: the second job's bad
    value ends the command in one line, exit 2, before the first job ran and
    before anything is written."""
    proc = cli_in_process("-m", "plant.m=1,-1", "duration=0.3", f"hydra.sweep.dir={tmp_path / 'sweep'}", cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.strip() == \
        "error: plant.m: must be a finite number > 0, got -1.0 (job #1: plant.m=-1 duration=0.3)", proc.stderr
    assert not (tmp_path / "sweep").exists()  # nothing written, so no job ran
    proc = cli_in_process("-m", "controller=glob(zzz*)", f"hydra.sweep.dir={tmp_path / 'sweep'}", cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.strip() == \
        "error: controller: glob(zzz*) matches no option: a sweep of no jobs", proc.stderr
    assert not (tmp_path / "sweep").exists()


# --- round three (issue 26): the commands' bad inputs end in one line -------------------------
def _one_line(proc, code: int, *parts: str) -> None:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == code and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert all(part in lines[0] for part in parts), (parts, lines)


def test_the_commands_refuse_a_bad_output_or_address_in_one_line(tmp_path):
    from tests.conftest import module_in_process

    afile = tmp_path / "afile"
    afile.write_text("mine")
    _one_line(module_in_process("cpsmc.io.layout", "--out", str(tmp_path), cwd=tmp_path), 2, "is a directory")
    deep = tmp_path / "no" / "such" / "x.json"
    _one_line(module_in_process("cpsmc.io.layout", "--out", str(deep), cwd=tmp_path), 2, "does not exist")
    assert not (tmp_path / "no").exists()  # no chain of parents created
    _one_line(module_in_process("cpsmc.studies.identify", "--quick", "--out", str(afile), cwd=tmp_path), 2,
              "exists and is not a directory")
    assert afile.read_text() == "mine"
    _one_line(module_in_process("cpsmc.tools.docs", str(tmp_path), cwd=tmp_path), 2, "is a directory")
    for url in ("notaurl", "http://127.0.0.1:8765", "ws://127.0.0.1:99999"):
        _one_line(module_in_process("cpsmc.io.live", url, cwd=tmp_path), 2, url, "not a live view's address")
    _one_line(module_in_process("cpsmc.tools.animate", str(afile), "-o", str(deep.with_suffix(".gif")), cwd=tmp_path),
              2, "-o", "does not exist")
    assert not (tmp_path / "no").exists()
    _one_line(module_in_process("cpsmc.io.live", "ws://127.0.0.1:1", cwd=tmp_path), 1, "no live view there")


def test_a_config_file_that_is_no_yaml_is_named_with_its_line_in_one_line(tmp_path):
    """PyYAML's first line is its context ("while parsing a flow sequence"): the
    error says the file, the line and column, and the problem."""
    from tests.conftest import cli_refusal

    cases = (("omega1: [1\n", "line 2, column 1: expected ',' or ']', but got '<stream end>'"),
             ("W: 1\nW: 2\n", "line 2, column 1: found duplicate key W"))
    for number, (text, said) in enumerate(cases):
        user = tmp_path / f"user{number}"
        (user / "gains").mkdir(parents=True)
        (user / "gains" / "asta_ode.yaml").write_text(text)
        proc = cli_refusal("--config-dir", str(user), "duration=0.1", cwd=tmp_path)
        _one_line(proc, 2, f"error: {user / 'gains' / 'asta_ode.yaml'}, {said}")


def test_a_job_whose_config_is_corrupt_is_marked_unreadable_and_the_others_reported(tmp_path):
    import cpsmc
    from tests.conftest import module_in_process

    sweep = tmp_path / "sweep"
    proc = cli_in_process("-m", "controller=sta,asta", "duration=0.3", f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    corrupt = next(sweep.glob("0_*")) / ".hydra" / "config.yaml"
    corrupt.write_text(": [not yaml\n")
    (sweep / "table.md").unlink()
    (sweep / ".fig_nominal.png.early").write_bytes(b"half a figure")  # an older version's, killed mid-draw
    proc = module_in_process("cpsmc.analysis.report", str(sweep), cwd=tmp_path)
    _one_line(proc, 0, str(corrupt), "marked unreadable")
    assert "| asta | nominal | ok |" in (sweep / "table.md").read_text()
    assert not list(sweep.glob(".fig_*"))  # a later report cleans what a killed one left
    frame = cpsmc.load_sweep(sweep)
    assert sorted(frame["status"]) == ["ok", "unreadable"]
    assert str(corrupt) in frame.loc[frame["status"] == "unreadable", "error"].iloc[0]
    # A metric that is no number (an edit by hand): that job is unreadable too, said, no traceback.
    edited = next(sweep.glob("1_*")) / "metrics.json"
    edited.write_text(json.dumps({**json.loads(edited.read_text()), "ise": "abc"}))
    proc = module_in_process("cpsmc.analysis.report", str(sweep), cwd=tmp_path)
    lines = proc.stderr.strip().splitlines()  # a line for each unreadable job
    assert proc.returncode == 0 and len(lines) == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert f"report: {edited}: ise is 'abc', not a number: that job is marked unreadable" in lines
    frame = cpsmc.load_sweep(sweep)
    assert sorted(frame["status"]) == ["unreadable", "unreadable"]
    assert f"{edited}: ise is 'abc', not a number" in set(frame["error"])


def test_python_m_cpsmc_virtual_cart_is_the_virtual_cart_program(tmp_path):
    import sys

    bad = subprocess.run([sys.executable, "-m", "cpsmc.hal.can.virtual_cart", "--duration", "-1"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--duration: must be a finite number of seconds > 0" in bad.stderr
    ran = subprocess.run([sys.executable, "-m", "cpsmc.hal.can.virtual_cart", "--duration", "0.2",
                          "--channel", f"vc-{os.getpid()}"], cwd=tmp_path, capture_output=True, text=True,
                         timeout=120)
    assert ran.returncode == 0 and "virtual cart (ode)" in ran.stdout, ran.stderr
    assert json.loads(ran.stdout.strip().splitlines()[-1])["accepted_frames"] == 0
