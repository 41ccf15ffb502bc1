"""The CAN HAL: protocol checks, the virtual cart's firmware safety, the
controller's stale-sensor abort, and one back-to-back suite over each transport."""

import json
import os
import shutil
import socket
import subprocess
import sys
import time

import can
import numpy as np
import pytest

from cpsmc.config.build import build
from cpsmc.config.compose import compose
from cpsmc.hal.can import virtual_cart as vc
from cpsmc.hal.can.backend import make_virtual_cart
from cpsmc.hal.can.cart import CanLink
from cpsmc.hal.can.protocol import CartProtocol, FrameRejected
from tests.test_cli import ROOT, run_cli
from tests.wallclock import cart_stalled, once_more_after_a_stall, run_hil, stopped_for


# --- protocol -------------------------------------------------------------------------
def test_protocol_rejects_corrupt_repeated_foreign_and_short_frames():
    tx, rx = CartProtocol(), CartProtocol()
    good = tx.encode("MotorCommandFront", Voltage=1.5, Enable=1, SessionId=1)
    assert rx.decode(good)[1]["Voltage"] == pytest.approx(1.5)
    with pytest.raises(FrameRejected, match="stale_counter"):
        rx.decode(good)  # the same frame again: a repeat or a replay
    corrupt = tx.encode("MotorCommandFront", Voltage=2.0, Enable=1, SessionId=1)
    data = bytearray(corrupt.data)
    data[0] ^= 0x01
    with pytest.raises(FrameRejected, match="bad_crc"):
        rx.decode(can.Message(arbitration_id=corrupt.arbitration_id, data=bytes(data), is_extended_id=False))
    moved = tx.encode("MotorCommandFront", Voltage=2.0, Enable=1, SessionId=1)  # valid payload, other id
    with pytest.raises(FrameRejected, match="bad_crc"):
        rx.decode(can.Message(arbitration_id=0x101, data=moved.data, is_extended_id=False))
    with pytest.raises(FrameRejected, match="unknown_id"):
        rx.decode(can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False))
    with pytest.raises(FrameRejected, match="bad_length"):
        rx.decode(can.Message(arbitration_id=0x100, data=bytes(4), is_extended_id=False))
    assert dict(rx.rejected) == {"stale_counter": 1, "bad_crc": 2, "unknown_id": 1, "bad_length": 1}
    # A few lost frames in between are fine: counters may jump.
    for _ in range(3):
        tx.encode("MotorCommandFront", Voltage=0.0, Enable=1, SessionId=1)
    assert rx.decode(tx.encode("MotorCommandFront", Voltage=0.5, Enable=1, SessionId=1))[0] == "MotorCommandFront"


def test_dbc_states_every_frames_cycle_time():
    p = CartProtocol()
    assert p.cycle_time_s("MotorCommandFront") == 0.01 and p.cycle_time_s("HeartbeatCart") == 0.1
    assert p.cycle_time_s("EmergencyStop") is None  # event-driven


# --- the virtual cart, driven with explicit times -----------------------------------------
def _pair(channel):
    exp = build(compose(["hal=can", "plant=ode"]))
    cart_bus = can.Bus(interface="virtual", channel=channel)
    ctrl_bus = can.Bus(interface="virtual", channel=channel)
    cart = make_virtual_cart(exp, cart_bus, np.random.default_rng(0))
    ctrl = CanLink(ctrl_bus, CartProtocol())
    return cart, ctrl, (cart_bus, ctrl_bus)


#: The session the hand-driven tests hold the cart in (its commands carry it).
SID = 0x5A


def _hold(cart, ctrl, now=0.0):
    """Start the cart and open session SID on it, as a controller's bring-up does."""
    cart.start(now)
    ctrl.send("Session", Command=1, SessionId=SID, ResetPhysics=0)
    _deliver(cart, now)
    ctrl.poll(0.05)
    assert ctrl.take("SessionAck")[0]["Result"] == 0


def _deliver(cart, now):
    for name, signals, _ in cart.link.receive(0.05):
        cart.handle(name, signals, now)


def test_the_cart_acts_on_every_session_frame_in_order_and_on_those_sent_before_it_stops(request):
    """Frames that wait together are each handled with their own signals: a
    Close and another node's Open read in one wait are a release, then a new
    session (not the Open twice, the Close lost). And what has arrived when
    the cart's thread is told to stop (a run's last motor stop and Close)
    still acts on it; an Open then is not answered (the cart is going away)."""
    import threading

    cart, ctrl, buses = _pair(request.node.name)
    try:
        ctrl.send("Session", Command=1, SessionId=SID, ResetPhysics=0)  # (Command: 1 Open, 2 Close)
        ctrl.send("MotorCommandFront", Voltage=2.0, Enable=1, SessionId=SID)
        ctrl.send("Session", Command=2, SessionId=SID, ResetPhysics=0)
        ctrl.send("Session", Command=1, SessionId=SID + 1, ResetPhysics=1)
        cart.run(threading.Event(), duration=0.05)  # all four wait for its first read
        assert cart.crash is None
        said = [what for _, what in cart.events if "session" in what]
        assert said == [f"session 0x{SID:04X} opened", f"session 0x{SID:04X} closed",
                        f"session 0x{SID + 1:04X} opened"], cart.events
        assert cart.holder == SID + 1 and cart.sessions == 2 and cart.volts.tolist() == [0.0, 0.0]
        acks = [signals["Result"] for name, signals, _ in ctrl.receive(0.05) if name == "SessionAck"]
        assert acks == [0, 0]  # both Opens accepted, each answered (Result 0)
        ctrl.send("Session", Command=2, SessionId=SID + 1, ResetPhysics=0)
        ctrl.send("Session", Command=1, SessionId=SID + 2, ResetPhysics=0)
        stop = threading.Event()
        stop.set()  # told to stop before it read them
        cart.run(stop)
        assert cart.holder is None and cart.events[-1][1] == f"session 0x{SID + 1:04X} closed", cart.events
        assert "SessionAck" not in [name for name, _, _ in ctrl.receive(0.05)]
    finally:
        for b in buses:
            b.shutdown()


def test_cart_watchdog_clamp_and_rejection(request):
    cart, ctrl, buses = _pair(request.node.name)
    try:
        _hold(cart, ctrl)
        ctrl.send("MotorCommandFront", Voltage=30.0, Enable=1, SessionId=SID)    # above V_max = 12
        ctrl.send("MotorCommandRear", Voltage=-3.0, Enable=1, SessionId=SID)
        _deliver(cart, 0.0)
        assert cart.state == vc.RUNNING and cart.volts[0] == 12.0 and cart.volts[1] == -3.0
        # A corrupted command is rejected and counted; the held voltage stays.
        msg = ctrl.protocol.encode("MotorCommandRear", Voltage=5.0, Enable=1, SessionId=SID)
        bad = bytearray(msg.data)
        bad[7] ^= 0xFF
        ctrl.bus.send(can.Message(arbitration_id=msg.arbitration_id, data=bytes(bad), is_extended_id=False))
        ctrl.bus.send(ctrl.protocol.encode("MotorCommandFront", Voltage=1.0, Enable=1, SessionId=SID))
        replay = ctrl.protocol.encode("MotorCommandFront", Voltage=2.0, Enable=1, SessionId=SID)
        ctrl.bus.send(replay)
        ctrl.bus.send(replay)  # the same counter twice
        _deliver(cart, 0.01)
        assert cart.link.protocol.rejected == {"bad_crc": 1, "stale_counter": 1}
        assert cart.volts[1] == -3.0 and cart.volts[0] == 2.0
        cart.tick(0.04)
        assert cart.state == vc.RUNNING
        cart.tick(0.0601)  # 50.1 ms since the last valid command
        assert cart.state == vc.WATCHDOG and np.all(cart.volts == 0.0)
        # The status frames say so, with the rejection count.
        ctrl.poll(0.05)
        status = ctrl.latest["MotorStatusFront"][0]
        assert status["State"] == vc.WATCHDOG and status["Rejected"] == 2
    finally:
        for b in buses:
            b.shutdown()


def test_the_cart_applies_only_the_commands_of_the_session_it_serves(request):
    """Motor commands carry their SessionId: before any session, or from a node
    that is not the holder (one that learned nothing, or a stale controller),
    they are rejected as foreign_session and keep no watchdog alive."""
    cart, ctrl, buses = _pair(request.node.name)
    try:
        cart.start(0.0)
        ctrl.send("MotorCommandFront", Voltage=3.0, Enable=1, SessionId=SID)  # no session yet
        _deliver(cart, 0.0)
        assert cart.volts[0] == 0.0 and cart.link.protocol.rejected == {"foreign_session": 1}
        _hold(cart, ctrl, 0.01)
        ctrl.send("MotorCommandFront", Voltage=3.0, Enable=1, SessionId=SID)
        _deliver(cart, 0.02)
        assert cart.volts[0] == 3.0 and cart.state == vc.RUNNING
        for t in (0.03, 0.05, 0.0701):  # another node's commands, every 20 ms
            ctrl.send("MotorCommandFront", Voltage=-9.0, Enable=1, SessionId=SID + 1)
            _deliver(cart, t)
            cart.tick(t)
        assert cart.link.protocol.rejected == {"foreign_session": 4}
        assert cart.state == vc.WATCHDOG and cart.volts[0] == 0.0  # 50 ms since the holder's last command
        for t in (0.5, 0.9):  # nor do they keep the silent holder's session alive
            ctrl.send("MotorCommandFront", Voltage=-9.0, Enable=1, SessionId=SID + 1)
            _deliver(cart, t)
        cart.tick(1.03)  # 1.01 s after the holder's last frame
        assert cart.holder is None
    finally:
        for b in buses:
            b.shutdown()


def test_cart_track_limit_is_a_latched_emergency_stop(request):
    cart, ctrl, buses = _pair(request.node.name)
    try:
        _hold(cart, ctrl)
        cart.plant.x[2] = 2.5  # beyond the 2 m track limit
        ctrl.send("MotorCommandFront", Voltage=3.0, Enable=1, SessionId=SID)
        _deliver(cart, 0.0)
        cart.tick(0.001)
        assert cart.state == vc.ESTOP and np.all(cart.volts == 0.0)
        ctrl.poll(0.05)
        assert ctrl.latest["EmergencyStop"][0]["Reason"] == vc.REASON_TRACK_LIMIT
        ctrl.send("MotorCommandFront", Voltage=3.0, Enable=1, SessionId=SID)  # ignored until reset
        _deliver(cart, 0.002)
        assert cart.state == vc.ESTOP and cart.volts[0] == 0.0
    finally:
        for b in buses:
            b.shutdown()


def test_controller_aborts_on_stale_sensors_with_motors_zero(request):
    """A cart that stops answering: the loop zeroes the motors within 2 periods."""
    stop_answering_at = {}

    original = vc.VirtualCart.send_sensors

    def flaky(self):
        if self.t_physics0 is None:  # a probe of bring-up: not yet the run
            original(self)
            return
        stop_answering_at.setdefault("t", self.link.clock() + 0.3)
        if self.link.clock() < stop_answering_at["t"]:
            original(self)

    def once():
        stop_answering_at.clear()
        vc.VirtualCart.send_sensors = flaky
        try:
            return run_hil(build(compose(["hal=can", "duration=2", f"hal.can.channel={request.node.name}"])))
        finally:
            vc.VirtualCart.send_sensors = original

    metrics, loop, cart = once_more_after_a_stall(lambda attempt: once(),
                                                  good=lambda r: 0.25 < r[0]["duration_s"] < 0.5, loop=lambda r: r[1])
    assert metrics["status"] == "aborted" and metrics["abort_reason"] == "stale sensor data"
    assert 0.25 < metrics["duration_s"] < 0.5, loop
    assert cart.volts == [0.0, 0.0]  # the last commands received were zero


# --- one suite over each transport ---------------------------------------------------------
def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _socketcan_vcan0():
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError):
        return "this kernel has no SocketCAN (AF_CAN sockets are not available)"
    with s:
        try:
            s.bind(("vcan0",))
        except OSError:
            return "no vcan0 interface (run hil/vcan.sh as root)"
    return None


@pytest.fixture(params=["virtual", "virtual-thread", "remote", "unix_datagram", "socketcan"])
def transport(request, tmp_path):
    """(overrides for experiments/run.py, cart process or None). ``virtual``: the
    run's own cart in its own process; ``virtual-thread``: in a thread of the run's."""
    kind = request.param
    extra = []
    if kind.startswith("virtual"):
        yield ["hal.can.interface=virtual", f"hal.can.channel=suite{os.getpid()}",
               f"hal.virtual_cart_process={kind == 'virtual'}"], None
        return
    if kind == "socketcan":
        reason = _socketcan_vcan0()
        if reason:
            pytest.skip(reason)
        interface, channel, hub = "socketcan", "vcan0", None
    elif kind == "unix_datagram":
        # The 1 kHz set-up (benchmarks/bench_hil.py): its busy-waiting loop is tested here.
        interface, channel, hub = "unix_datagram", f"/tmp/cpsmc-suite-{os.getpid()}", None
        extra = ["hal.busy_wait=true"]
    else:
        port = _free_port()
        hub = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", f"hub{port}",
                                "-H", "127.0.0.1", "-p", str(port)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        interface, channel = "remote", f"ws://127.0.0.1:{port}/"
        deadline = time.time() + 10
        while time.time() < deadline:  # wait for the hub to listen
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                time.sleep(0.1)
    cart = subprocess.Popen([sys.executable, str(ROOT / "hil" / "virtual_cart.py"), "--plant", "ode",
                             "--interface", interface, "--channel", channel, "--duration", "30"],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert "ready" in cart.stdout.readline()
        yield [f"hal.can.interface={interface}", f"hal.can.channel={channel}", "hal.virtual_cart=false",
               *extra], cart
    finally:
        cart.terminate()
        cart.wait(timeout=10)
        if hub is not None:
            hub.terminate()
            hub.wait(timeout=10)
        if interface == "unix_datagram":  # (a channel directory outlives its cart)
            shutil.rmtree(channel, ignore_errors=True)




def test_hil_run_stays_up_over_the_transport(transport, tmp_path):
    overrides, cart = transport

    def hil_run(out):
        # One second, 100 periods: every frame of each is checked below; the ten-second run
        # (test_ten_second_hil_run_with_asta_at_100hz_stays_up) is the one that runs long.
        proc = run_cli("hal=can", "controller=asta", "duration=1", *overrides, f"hydra.run.dir={out}",
                       cwd=tmp_path, timeout=120)
        assert proc.returncode == 0, proc.stderr
        return json.loads((out / "metrics.json").read_text())

    # The cart process serves a second session if a stall makes a rerun necessary. On a
    # transport of this machine a frame is lost only when its receiver was not run and its
    # queue overflowed (cpsmc.hal.can.unixbus counts the drop); more than six lost frames
    # of one id read as a stale counter. So a Sync asked again (the cart's answer came
    # late) or stale counters alone are a measured stall, as late wake-ups are.
    def starved(r):
        loop = r[1]["loop"]
        return loop["sync_retries"] > 0 or set(loop["frames_rejected"]) == {"stale_counter"}

    def attempt(number):
        """(run directory, metrics, largest |θ| of the first half second and of the second, rad)."""
        from cpsmc.analysis.report import load_trajectory

        out = tmp_path / f"run{number}"
        metrics = hil_run(out)
        theta = np.abs(load_trajectory(out / "run.mcap")["state.theta"])
        half = len(theta) // 2
        return out, metrics, (theta[:half].max(), theta[half:].max())

    def good(r):
        first, second = r[2]
        return r[1]["status"] == "ok" and r[1]["loop"]["frames_rejected"] == {} and second < first

    out, m, (first, second) = once_more_after_a_stall(attempt, good=good, loop=lambda r: r[1]["loop"],
                                                      starved=starved)
    assert m["status"] == "ok", m
    loop = m["loop"]
    assert loop["cycles"] + loop["skipped_periods"] == 100 and loop["frames_rejected"] == {}, loop
    # Timing is reported, not asserted here (benchmarks/bench_hil.py holds the targets).
    assert loop["missed_deadlines"] >= 0 and loop["latency_p99_s"] > 0
    from mcap.reader import make_reader
    with open(out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.id: c.topic for c in summary.channels.values()}
        attachments = [a.name for a in reader.iter_attachments()]
        frames = [json.loads(m.data) for _, c, m in reader.iter_messages(topics=["/can/frames"])]
    assert "/can/frames" in topics.values() and "cart.dbc" in attachments
    # Every frame sent and received is in the log, once, in order, decoded.
    assert len(frames) == loop["frames_sent"] + loop["frames_received"] + sum(loop["frames_rejected"].values())
    assert [f["t"] for f in frames] == sorted(f["t"] for f in frames)
    commands = [f for f in frames if f["name"] == "MotorCommandFront"]
    assert commands and all(f["direction"] == "tx" and "Voltage" in f["signals"] for f in commands)
    # The second shows the loop bringing the pendulum back: the swing of its second half is
    # smaller than that of its first (a loop the transport made unstable swings wider or
    # drifts away instead). The response is underdamped (it swings past upright and back
    # within the second), so the last angle alone depends on the phase at which the second
    # ends, which the transport's delay and a stall shift; the ten-second run checks where
    # it settles.
    assert second < first, (first, second)
    if cart is not None:
        cart.terminate()
        report = json.loads(cart.communicate(timeout=10)[0].strip().splitlines()[-1])
        assert report["rejected_frames"] == {} and "physics started" in report["events"]


def test_ten_second_hil_run_with_asta_at_100hz_stays_up(tmp_path):
    # A stall of either process lets the cart drift on held commands: the end state is
    # part of what a rerun (once, after a stall either end measured) must get right.
    metrics, loop, cart = once_more_after_a_stall(
        lambda attempt: run_hil(build(compose(["hal=can", "controller=asta", "duration=10",
                                               f"hal.can.channel=ten_s_{attempt}"]))),
        good=lambda r: r[0]["status"] == "ok" and abs(r[0]["cart"]["true_state_end"][0]) < 0.05,
        loop=lambda r: r[1], starved=lambda r: cart_stalled(r[1], r[2]))
    assert metrics["status"] == "ok" and loop["cycles"] + loop["skipped_periods"] == 1000, (metrics.get("abort_reason"), loop,
                                                                  metrics.get("cart"))
    assert abs(metrics["cart"]["true_state_end"][0]) < 0.05  # the true pendulum, in the cart
    assert cart.rejected == {} and cart.pid != os.getpid()  # the default: the cart in a process of its own


def test_a_cart_process_that_cannot_start_says_why_and_leaves_no_channel(tmp_path, monkeypatch):
    import tempfile

    from cpsmc.hal.can.cart_host import CartProcess

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where the run's channel is made

    def no_bus(channel):
        raise OSError("no bus here")

    with pytest.raises(RuntimeError, match=r"^the virtual cart's process did not start: OSError: no bus here$"):
        CartProcess(no_bus, lambda bus: None)
    assert list(tmp_path.iterdir()) == []


def test_a_spinning_loop_beside_its_cart_process_needs_a_second_cpu(monkeypatch):
    from cpsmc.common.errors import ConfigError

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    build(compose(["hal=can", "hal.busy_wait=true"]))  # two CPUs: the cart process has one of its own
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})  # as under taskset -c 0
    with pytest.raises(ConfigError, match="^hal.busy_wait: must be false on one CPU"):
        build(compose(["hal=can", "hal.busy_wait=true"]))


def test_udp_multicast_is_refused_outside_a_private_network_namespace(tmp_path):
    from cpsmc.hal.can.cart import only_loopback, open_bus
    if only_loopback():
        pytest.skip("running inside a loopback-only namespace: udp_multicast is allowed here")
    with pytest.raises(ValueError, match="udp_multicast sends off the machine"):
        open_bus("udp_multicast", "239.74.163.2")
    proc = run_cli("hal=can", "hal.virtual_cart=false", "hal.can.interface=udp_multicast",
                   "hal.can.channel=239.74.163.2", "duration=1", f"hydra.run.dir={tmp_path / 'r'}", cwd=tmp_path)
    assert proc.returncode == 2 and "udp_multicast sends off the machine" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "r").exists()


def test_a_held_cart_is_asked_again_every_tenth_of_a_second_then_refused_naming_the_holder(request, monkeypatch):
    """A cart another session holds (one that never falls silent here): bring-up
    asks again every 0.1 s, not at every frame the busy bus brings, until
    hal.connect_timeout_s, then ends with the holder named and motors at zero."""
    # The cart as a thread of this process: the test counts its calls here.
    opens = []
    start, session = vc.VirtualCart.start, vc.VirtualCart._session

    def held(self, now):
        start(self, now)
        self.holder, self.holder_heard = 0x1111, now + 3600  # another controller, alive all along

    def counted(self, signals, now):
        opens.append(now)
        session(self, signals, now)

    monkeypatch.setattr(vc.VirtualCart, "start", held)
    monkeypatch.setattr(vc.VirtualCart, "_session", counted)

    def attempt(number):
        opens.clear()
        exp = build(compose(["hal=can", "duration=1", f"hal.can.channel={request.node.name}_{number}",
                             "hal.connect_timeout_s=0.6", "hal.virtual_cart_process=false"]))
        return run_hil(exp)

    # Bring-up waits 0.1 s after each answer: a gap of half as much again between two
    # asks is the machine not running this process (no loop ran to say so itself).
    metrics, loop, cart = once_more_after_a_stall(
        attempt, good=lambda r: 4 <= len(opens) <= 8, loop=lambda r: r[1],
        starved=lambda r: len(opens) < 2 or max(b - a for a, b in zip(opens, opens[1:])) > 0.15)
    assert metrics["status"] == "aborted"
    assert metrics["abort_reason"] == ("the cart is held by another controller (session 0x1111); it is free once "
                                       "that one closes or falls silent for 1 s (asked for 0.6 s)")
    assert 4 <= len(opens) <= 8, opens  # about one per 0.1 s over 0.6 s (a flood would be hundreds)
    assert loop["cycles"] == 0 and cart.volts == [0.0, 0.0]


def test_bring_up_needs_the_carts_answer_to_a_first_sync(request, monkeypatch):
    """A cart that sends heartbeats but never sensor frames: the loop does not
    start, the motors stay at zero, and the reason says what was missing.
    The run's own cart process is slower to start than hal.connect_timeout_s
    (as on a loaded machine): that start is the simulator's, not the cart's
    answer, so bring-up still waits for the cart and names what it missed."""
    from cpsmc.hal.can import backend
    exp = build(compose(["hal=can", "duration=2", f"hal.can.channel={request.node.name}",
                         "hal.connect_timeout_s=0.3"]))
    make = backend.make_virtual_cart

    def slow_to_start(*args):
        time.sleep(0.6)  # (in the forked child: twice the connect timeout)
        return make(*args)

    monkeypatch.setattr(backend, "make_virtual_cart", slow_to_start)
    original = vc.VirtualCart.send_sensors
    vc.VirtualCart.send_sensors = lambda self: None  # heartbeats, status, but no sensor frames
    t = time.perf_counter()
    try:
        metrics, loop, cart = run_hil(exp)
    finally:
        vc.VirtualCart.send_sensors = original
    assert time.perf_counter() - t < 5
    assert metrics["status"] == "aborted"
    assert metrics["abort_reason"] == "the cart sent no sensor frames within 0.3 s of a Sync"
    assert loop["cycles"] == 0 and cart.volts == [0.0, 0.0]


def test_a_cart_that_dies_mid_run_is_named_silent_not_late(request, monkeypatch):
    """The cart is gone 0.3 s into the run (killed, hung, unplugged: nothing
    more from it on the bus, heartbeat included): the controller's run says
    the cart fell silent, with its last heartbeat's time, not that its data
    was late."""
    from cpsmc.hal.can import virtual_cart as vc
    gone_at = {}

    def silenced(original):
        def method(self, *args):
            if self.t_physics0 is not None:
                gone_at.setdefault("t", self.link.clock() + 0.3)
                if self.link.clock() >= gone_at["t"]:
                    return None  # no sensors, no status, no heartbeat: the cart is gone
            return original(self, *args)
        return method

    monkeypatch.setattr(vc.VirtualCart, "send_sensors", silenced(vc.VirtualCart.send_sensors))
    monkeypatch.setattr(vc.VirtualCart, "tick", silenced(vc.VirtualCart.tick))

    def attempt(number):
        gone_at.clear()
        return run_hil(build(compose(["hal=can", "duration=2", f"hal.can.channel={request.node.name}_{number}"])))

    # A stall before the cart goes makes the data stale first (a stop for that reason): once more.
    metrics, loop, cart = once_more_after_a_stall(
        attempt, good=lambda r: stopped_for(r[0], "cart silent"), loop=lambda r: r[1])
    assert metrics["status"] == "aborted", metrics
    assert metrics["abort_reason"].startswith("cart silent: no frame from the cart for 0.35 s (its HeartbeatCart: the last at t = "), metrics
    last = float(metrics["abort_reason"].split("t = ")[1].split(" s")[0])
    assert 0.0 < last < metrics["duration_s"] + 0.1


def test_an_exception_in_the_cart_s_period_is_an_emergency_stop_and_the_cart_serves_on(request, monkeypatch):
    """Nothing a frame carries takes the cart down: an exception in its
    period stops the motors, latches an EmergencyStop (reason CartFault) the
    controller hears, and the cart goes on serving (heartbeats, sessions)."""
    from cpsmc.hal.can import virtual_cart as vc
    original = vc.VirtualCart.send_sensors
    fail_at = {}

    def failing_once(self):
        if self.t_physics0 is not None:
            fail_at.setdefault("t", self.link.clock() + 0.3)
            if self.link.clock() >= fail_at["t"] and not self.faults:
                raise OverflowError("injected: a reading beyond what the cart can encode")
        original(self)

    monkeypatch.setattr(vc.VirtualCart, "send_sensors", failing_once)

    def attempt(number):
        fail_at.clear()
        return run_hil(build(compose(["hal=can", "duration=2", f"hal.can.channel={request.node.name}_{number}"])))

    # A stall before the exception makes the data stale first (a stop for that reason): once more.
    metrics, loop, cart = once_more_after_a_stall(
        attempt, good=lambda r: r[0].get("abort_reason") == "emergency stop from the cart", loop=lambda r: r[1])
    assert metrics["status"] == "aborted" and metrics["abort_reason"] == "emergency stop from the cart", metrics
    assert cart.faults == ["OverflowError: injected: a reading beyond what the cart can encode"]
    assert "cart fault: OverflowError: injected: a reading beyond what the cart can encode" in metrics["cart"]["events"]
    assert cart.crash is None and cart.volts == [0.0, 0.0]  # it served to the end, motors off


def test_a_foreign_session_on_the_bus_aborts_the_run_with_a_safe_stop(request):
    """Another node learns the session from its Open, closes it and opens its
    own (resetting the physics): the controller sees it on the bus and stops
    the run safely, with a reason, instead of reporting ok."""
    import threading

    import can

    from cpsmc.hal.can.protocol import SESSION_COMMAND, CartProtocol

    def intruder(channel, done):
        protocol = CartProtocol()
        with can.Bus(interface="virtual", channel=channel) as bus:
            session = None
            while session is None and not done.is_set():  # the holder's Open names its session
                msg = bus.recv(0.05)
                if msg is not None and msg.arbitration_id == protocol._by_name["Session"].frame_id:
                    name, signals = protocol.decode(msg)
                    if signals["Command"] == SESSION_COMMAND["Open"]:
                        session = int(signals["SessionId"])
            if done.wait(0.5):
                return
            bus.send(protocol.encode("Session", Command=SESSION_COMMAND["Close"], SessionId=session, ResetPhysics=0))
            if done.wait(0.05):  # (the cart answers the Close before the Open arrives)
                return
            bus.send(protocol.encode("Session", Command=SESSION_COMMAND["Open"], SessionId=(session + 1) % 65536 or 1,
                                     ResetPhysics=1))
            done.wait(5)

    def attempt(number):
        channel = f"takeover-{request.node.name}-{os.getpid()}-{number}"
        done = threading.Event()
        thread = threading.Thread(target=intruder, args=(channel, done), daemon=True)
        thread.start()
        try:
            # The cart as a thread of this process, on python-can's virtual bus: the intruder joins that bus.
            return run_hil(build(compose(["hal=can", "duration=3", f"hal.can.channel={channel}",
                                          "hal.virtual_cart_process=false"])))
        finally:
            done.set()
            thread.join(timeout=10)

    # A stall before the takeover makes the data stale first (a stop for that reason): once more.
    metrics, loop, cart = once_more_after_a_stall(
        attempt, good=lambda r: stopped_for(r[0], "session taken over: "), loop=lambda r: r[1])
    assert metrics["status"] == "aborted", metrics
    assert metrics["abort_reason"].startswith("session taken over: "), metrics["abort_reason"]
    assert metrics["duration_s"] < 2.5 and cart.volts == [0.0, 0.0]


def test_the_state_codes_are_the_dbc_s_value_tables():
    """Both CAN nodes read their state, reason and source codes from cart.dbc
    (via cantools); the cart interface's enums, which the loop and the
    simulated cart use without the CAN package, are the same tables."""
    from cpsmc.hal.can import protocol
    from cpsmc.hal.interface import CartState, StopReason, StopSource

    text = protocol.DBC_PATH.read_text()
    assert protocol.CART_STATE["EmergencyStop"] == 3 and 'EmergencyStop' in text
    for table in (protocol.CART_STATE, protocol.STOP_REASON, protocol.STOP_SOURCE, protocol.SESSION_COMMAND):
        assert table and all(f'{value} "{name}"' in text for name, value in table.items())
    for codes, table in ((CartState, protocol.CART_STATE), (StopReason, protocol.STOP_REASON),
                         (StopSource, protocol.STOP_SOURCE)):
        assert {member.name: member.value for member in codes} == table, codes.__name__


def test_a_simulated_run_imports_no_pymunk_and_no_matplotlib(tmp_path):
    """What a job does not use is not imported: an ode run (and its sweep
    start-up, which registers every plant's and cart's schema) imports no
    pymunk, no matplotlib, and nothing of the CAN link (python-can,
    cantools, the DBC)."""
    import subprocess
    import sys

    code = ("import sys; from cpsmc.app.cli import console_main; sys.argv = ['cpsmc', 'duration=0.2', "
            f"'hydra.run.dir={tmp_path}']\n"
            "try:\n    console_main()\nfinally:\n"
            "    print(sorted(m for m in ('pymunk', 'matplotlib', 'can', 'cantools', 'cpsmc.hal.can.protocol')"
            " if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[]", proc.stdout


def test_a_value_beyond_its_signal_s_range_is_sent_at_the_limit_and_counted():
    """A real sensor saturates: a reading the DBC cannot carry (a whipping
    pendulum's rate, a stalled motor's current) goes out at the signal's
    nearest limit and is counted; not a number is refused, not sent as 0."""
    from cpsmc.hal.can.protocol import CartProtocol

    sender, receiver = CartProtocol(), CartProtocol()
    nan, inf = float("nan"), float("inf")
    # (gyro sent, gyro received), (acceleration sent, received): rad/s, m/s².
    sent = [((16.9, 16.3835), (327.0, 32.767)), ((-40.0, -16.384), (-50.0, -32.768)),
            ((inf, 16.3835), (inf, 32.767)), ((-inf, -16.384), (-inf, -32.768)), ((1.0, 1.0), (10.0, 10.0))]
    for (gyro, gyro_got), (accel, accel_got) in sent:
        _, got = receiver.decode(sender.encode("ImuFeedback", GyroRate=gyro, AccelTangential=accel, AccelAxial=0.0))
        assert got["GyroRate"] == pytest.approx(gyro_got, abs=5e-4), (gyro, got)
        assert got["AccelTangential"] == pytest.approx(accel_got, abs=1e-3), (accel, got)
    _, status = receiver.decode(sender.encode("MotorStatusFront", Voltage=1.0, Current=40.0, State=1, Rejected=3))
    assert status["Current"] == pytest.approx(32.767) and status["Rejected"] == 3
    assert sender.saturated == {"ImuFeedback.GyroRate": 4, "ImuFeedback.AccelTangential": 4,
                                "MotorStatusFront.Current": 1}
    with pytest.raises(ValueError, match=r"^ImuFeedback.GyroRate: not a number"):  # no reading: no value sent
        sender.encode("ImuFeedback", GyroRate=nan, AccelTangential=0.0, AccelAxial=0.0)
