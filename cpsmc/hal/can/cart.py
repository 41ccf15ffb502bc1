"""``hal=can``: the HAL over CAN, frames of ``hil/cart.dbc`` through cantools
on any python-can interface (virtual, remote, serial, socketcan...).

:class:`CanLink` owns the bus and the protocol: it sends frames, drains and
checks received ones (rejects are counted, never raised), keeps the newest
decoded signals of every message with their receive time, and keeps a record
of every frame for the MCAP log. The devices read from and write to it.
"""

from __future__ import annotations

import collections
from typing import Optional

import can
import numpy as np

from cpsmc.hal.base import Encoder, Imu, Motor
from cpsmc.hal.can.protocol import (CONTROLLER_STATE, SESSION_COMMAND, SESSION_RESULT, STOP_SOURCE,
                                CartProtocol, FrameRejected)
from cpsmc.hal.interface import CartInterface, MotorDrive, SensorFrame
from cpsmc.hal.sensors import EncoderReading, ImuReading

AXLE_COMMANDS = ("MotorCommandFront", "MotorCommandRear")
SENSOR_FRAMES = {"EncoderFeedback", "ImuFeedback"}
SOURCE_CONTROLLER = STOP_SOURCE["Controller"]
RUNNING = CONTROLLER_STATE["Running"]
SESSION_REFUSED = {
    SESSION_RESULT["Busy"]: "the cart is held by another controller (session 0x{holder:04X}); "
                            "it is free once that one closes or falls silent for 1 s",
    SESSION_RESULT["OperatorStop"]: "the cart's operator stop is latched: release it at the cart",
    SESSION_RESULT["OffTrack"]: "the cart is beyond its track limit: bring it back, then run again",
}


def only_loopback() -> bool:
    """True inside a network namespace whose only interface is loopback
    (``unshare -rn``): nothing sent can leave the machine."""
    import socket

    try:  # this namespace's interfaces (sysfs may still show the host's)
        return [name for _, name in socket.if_nameindex()] == ["lo"]
    except OSError:
        return False


def open_bus(interface: str, channel: str, bitrate: Optional[int] = None, **kwargs) -> can.BusABC:
    """A python-can bus; the bitrate goes only to interfaces that take one.
    ``udp_multicast`` is refused outside a loopback-only network namespace:
    it sends to the network, not just to this machine."""
    if interface == "udp_multicast" and not only_loopback():
        raise ValueError("hal.can.interface: udp_multicast sends off the machine; use it only "
                         "inside a private network namespace (unshare -rn), or use virtual or remote")
    if interface == "unix_datagram":  # ours: works without the package's entry point too
        from cpsmc.hal.can.unixbus import UnixDatagramBus

        return UnixDatagramBus(channel=channel, **kwargs)
    if interface in ("virtual", "remote", "udp_multicast"):
        return can.Bus(interface=interface, channel=channel, **kwargs)
    return can.Bus(interface=interface, channel=channel, bitrate=bitrate, **kwargs)


class CanLink:
    """One node's end of the cart link (``node``: CONTROLLER or CART)."""

    def __init__(self, bus: can.BusABC, protocol: Optional[CartProtocol] = None,
                 record_frames: bool = True, clock=None):
        import time

        self.bus = bus
        self.protocol = protocol or CartProtocol()
        self.protocol.warm_up()
        self.clock = clock or time.perf_counter
        self.latest: dict[str, tuple[dict, float]] = {}
        self.fresh: set[str] = set()
        self.received: collections.Counter = collections.Counter()
        self.sent: collections.Counter = collections.Counter()
        self.record_frames = record_frames
        self.spin = False  # wait_for polls without blocking (set by a busy-waiting loop)
        self.frames: list[tuple] = []  # (t, direction, id, data, name, signals or reason)

    def send(self, name: str, **signals) -> can.Message:
        msg = self.protocol.encode(name, **signals)
        t = self.clock()
        self.bus.send(msg)
        self.sent[name] += 1
        if self.record_frames:
            self.frames.append((t, "tx", msg.arbitration_id, bytes(msg.data), name, signals))
        return msg

    def _accept(self, msg: can.Message, now: float) -> Optional[tuple[str, dict, float]]:
        try:
            name, signals = self.protocol.decode(msg)
        except FrameRejected as exc:
            if self.record_frames:
                self.frames.append((now, "rx", msg.arbitration_id, bytes(msg.data), None, exc.reason))
            return None
        self.latest[name] = (signals, now)
        self.fresh.add(name)
        self.received[name] += 1
        if self.record_frames:
            self.frames.append((now, "rx", msg.arbitration_id, bytes(msg.data), name, signals))
        return name, signals, now

    def receive(self, timeout: float = 0.0) -> list[tuple[str, dict, float]]:
        """Handle every frame waiting (waiting up to ``timeout`` s for the
        first; a deadline already passed, a negative timeout, waits not at
        all); returns the valid ones in the order they arrived, each as
        (name, its signals, receive time on :attr:`clock`). :attr:`latest`
        keeps only the newest of each name: a node that must act on every
        frame (two Session frames in one wait) acts on these."""
        frames = []
        msg = self.bus.recv(max(0.0, timeout))  # (select() refuses a negative timeout)
        while msg is not None:
            if not msg.is_error_frame and not msg.is_remote_frame:
                frame = self._accept(msg, self.clock())
                if frame is not None:
                    frames.append(frame)
            msg = self.bus.recv(0.0)
        return frames

    def poll(self, timeout: float = 0.0) -> list[str]:
        """:meth:`receive`, for the names of the valid frames only."""
        return [name for name, _, _ in self.receive(timeout)]

    def wait_for(self, names: set[str], deadline: float) -> bool:
        """Poll until every message in ``names`` is fresh or ``deadline`` passes."""
        while not names <= self.fresh:
            remaining = deadline - self.clock()
            if remaining <= 0:
                self.poll(0.0)
                return names <= self.fresh
            self.poll(0.0 if self.spin else remaining)
        return True

    def take(self, name: str) -> Optional[tuple[dict, float]]:
        """The newest signals of ``name`` if they arrived since the last take."""
        if name not in self.fresh:
            return None
        self.fresh.discard(name)
        return self.latest[name]


class CanMotor(Motor):
    """Both axles' voltage commands, one frame each, in session ``session_id``
    (the cart applies only its holder's commands; 0: no session)."""

    def __init__(self, link: CanLink, V_max: float):
        super().__init__("can_motor", len(AXLE_COMMANDS), V_max)
        self.link = link
        self.enabled = True
        self.session_id = 0

    def _write(self, volts: np.ndarray) -> None:
        for name, v in zip(AXLE_COMMANDS, volts):
            self.link.send(name, Voltage=float(v), Enable=int(self.enabled), SessionId=self.session_id)


class CanEncoder(Encoder):
    def __init__(self, link: CanLink):
        super().__init__("can_encoder")
        self.link = link

    def _read(self) -> Optional[EncoderReading]:
        got = self.link.take("EncoderFeedback")
        if got is None:
            return None
        signals, t_rx = got
        return EncoderReading(int(signals["Counts"]), t_rx)


class CanImu(Imu):
    def __init__(self, link: CanLink):
        super().__init__("can_imu")
        self.link = link

    def _read(self) -> Optional[ImuReading]:
        got = self.link.take("ImuFeedback")
        if got is None:
            return None
        signals, t_rx = got
        return ImuReading(float(signals["GyroRate"]), float(signals["AccelTangential"]),
                          float(signals["AccelAxial"]), t_rx)


def compute_reserve(Ts: float) -> float:
    """The end of a period kept for estimate, control and commands (s): a
    fifth of it, and at least 0.3 ms (a cycle's worst case, with room:
    ``benchmarks/bench_hil.py`` reports the loop's latency)."""
    return max(0.2 * Ts, 3e-4)


class CanCart(CartInterface):
    """A cart over CAN, frames of ``hil/cart.dbc`` (the protocol lives here).

    activate: wait for HeartbeatCart, open a session (Session Open → SessionAck:
    counters resynchronised, the cart is ours, optionally reset to x0), probe
    Syncs for ``probe_s`` (warm-up), then a first Sync and its answer (which
    starts a virtual cart's physics). read: a
    Sync, then wait at most ``sync_wait`` of the period for encoder and IMU
    (a lost frame costs one retry, waiting until :func:`compute_reserve`
    before the period's end; a controller that woke after those deadlines
    polls once and runs the period on the previous readings: a late period
    keeps its deadline rather than wait for fresh data). write: both axles' voltages, and the
    controller's heartbeat every 100 ms. deactivate: motors to zero, Close."""

    def __init__(self, link: CanLink, V_max: float, drivetrain, Ts: float, sync_wait: float = 0.5,
                 connect_timeout_s: float = 10.0, reset_physics: bool = True, stop=None,
                 busy_wait: bool = False, probe_s: float = 0.2, watchdog_s: float = 0.05):
        self.link, self.Ts = link, Ts
        self.motor, self.encoder, self.imu = CanMotor(link, V_max), CanEncoder(link), CanImu(link)
        self.drivetrain = MotorDrive(drivetrain)
        self.sync_wait = sync_wait * Ts
        self.retry_wait = max(self.sync_wait, Ts - compute_reserve(Ts))
        self.connect_timeout_s, self.reset_physics, self.probe_s = connect_timeout_s, reset_physics, probe_s
        self.watchdog_s = watchdog_s  # the cart's, as configured (hal.watchdog_s)
        self.stop = stop or (lambda: False)
        link.spin = self.busy_wait = busy_wait
        self.period_us = int(round(Ts * 1e6))
        self.heartbeat_every = max(1, int(round(0.1 / Ts)))
        self.sync_retries = 0
        self.session_id: Optional[int] = None
        self.frame = SensorFrame()
        self._writes = 0
        self.t0 = 0.0

    # --- lifecycle ------------------------------------------------------------------
    def _wait(self, names: set, deadline: float, what: str) -> Optional[str]:
        link = self.link
        while not link.wait_for(names, min(deadline, link.clock() + 0.05)):
            if self.stop():  # Ctrl-C or SIGTERM during bring-up: no need to wait it out
                return "stopped"
            if link.clock() >= deadline:
                return what
        return None

    def activate(self, t: float) -> Optional[str]:
        """Bring-up before the clock starts (each step within connect_timeout_s).
        The first answer of a cold node is the slowest; it is not one of the
        loop's periods."""
        import os

        link, timeout = self.link, self.connect_timeout_s
        link.fresh.discard("HeartbeatCart")
        why = self._wait({"HeartbeatCart"}, link.clock() + timeout,
                         f"no cart on the bus (no HeartbeatCart within {timeout:g} s)")
        if why is not None:
            return why
        self.session_id = int.from_bytes(os.urandom(2), "little") or 1
        deadline = link.clock() + timeout
        busy = None  # the last Busy answer
        while True:
            link.send("Session", Command=SESSION_COMMAND["Open"], SessionId=self.session_id,
                      ResetPhysics=int(self.reset_physics))
            ack = self._answer(min(deadline, link.clock() + 0.1))
            # Busy: another session holds the cart. Ask again until the deadline: a
            # holder that died (a killed controller) frees it after 1 s of silence.
            if ack is not None and ack["Result"] != SESSION_RESULT["Busy"]:
                break
            busy = ack or busy
            if self.stop():
                return "stopped"
            if link.clock() >= deadline:
                if busy is not None:
                    ack = busy
                    break
                return f"the cart did not answer a session request within {timeout:g} s"
            if ack is not None:  # held: the next Open in 0.1 s, not a flood of them (poll returns at a frame)
                again = min(deadline, link.clock() + 0.1)
                while link.clock() < again and not self.stop():
                    link.poll(again - link.clock())
        if ack["Result"] != SESSION_RESULT["Accepted"]:
            self.session_id = None
            text = SESSION_REFUSED.get(int(ack["Result"]), "the cart refused the session (result {result})")
            if ack["Result"] == SESSION_RESULT["Busy"]:
                text += f" (asked for {timeout:g} s)"
            return text.format(holder=int(ack["Holder"]), result=int(ack["Result"]))
        self.motor.session_id = self.session_id  # its commands are this session's
        link.protocol.resync()
        for name in list(link.fresh):  # nothing from before the session counts
            link.fresh.discard(name)
        why = self._probe(timeout)
        if why is not None:
            return why
        link.send("Sync", PeriodUs=self.period_us)
        why = self._wait(SENSOR_FRAMES, link.clock() + timeout,
                         f"the cart sent no sensor frames within {timeout:g} s of a Sync")
        if why is not None:
            return why
        self.encoder.read()  # the cart's state at bring-up: the loop's readings start here
        self.imu.read()
        return None

    def _probe(self, timeout: float) -> Optional[str]:
        """Warm both nodes up before the clock starts: ``probe_s`` of probe
        Syncs (PeriodUs 0: answered, a virtual cart's physics not started),
        one per period. The first few hundred exchanges of a Python node run
        slower (its interpreter specialises its code as it runs); those are
        then not periods of the loop."""
        link = self.link
        for _ in range(int(round(self.probe_s / self.Ts))):
            t_next = link.clock() + self.Ts
            link.send("Sync", PeriodUs=0)
            why = self._wait(SENSOR_FRAMES, link.clock() + timeout,
                             f"the cart sent no sensor frames within {timeout:g} s of a Sync")
            if why is not None:
                return why
            self.encoder.read()
            self.imu.read()
            while link.clock() < t_next:
                link.poll(max(0.0, t_next - link.clock()))
        return None

    def _answer(self, deadline: float) -> Optional[dict]:
        """The SessionAck for our session, if one arrives by ``deadline``."""
        link = self.link
        while link.clock() < deadline:
            link.poll(max(0.0, min(0.01, deadline - link.clock())))
            got = link.take("SessionAck")
            if got is not None and int(got[0]["SessionId"]) == self.session_id:
                return got[0]
        return None

    def arm(self, t0: float) -> None:
        self.t0 = t0

    def silent(self, t: float) -> Optional[str]:
        """The cart is gone when no valid frame of its own (the DBC's CART
        messages: its heartbeat every 100 ms, its motor status every 10 ms,
        ...) comes within three and a half heartbeat periods from now: some
        forty frames, which no lossy link loses all of; its data was only
        late when one does."""
        link = self.link
        cycle = link.protocol.cycle_time_s("HeartbeatCart") or 0.1
        last = link.latest.get("HeartbeatCart", (None, None))[1]
        mine = [m.name for m in link.protocol.db.messages if "CART" in m.senders]
        before = sum(link.received[name] for name in mine)
        deadline = link.clock() + 3.5 * cycle
        while True:
            if sum(link.received[name] for name in mine) > before:
                return None
            remaining = deadline - link.clock()
            if remaining <= 0:
                break
            link.poll(min(0.01, remaining))
        when = "none since the session began" if last is None else f"the last at t = {last - self.t0:.3f} s"
        return f"cart silent: no frame from the cart for {3.5 * cycle:.2f} s (its HeartbeatCart: {when})"

    def deactivate(self, t: float) -> None:
        self.motor.stop(t)
        if self.session_id is not None:
            self.link.send("Session", Command=SESSION_COMMAND["Close"], SessionId=self.session_id,
                           ResetPhysics=0)
            self.session_id = None
            self.motor.session_id = 0

    @property
    def report(self) -> dict:
        """The link's counts, for the ``loop`` object of metrics.json."""
        return {"sync_retries": self.sync_retries,
                "frames_sent": int(sum(self.link.sent.values())),
                "frames_received": int(sum(self.link.received.values())),
                "frames_rejected": dict(self.link.protocol.rejected)}

    # --- one period -----------------------------------------------------------------
    def read(self, t: float) -> SensorFrame:
        link, f = self.link, self.frame
        link.send("Sync", PeriodUs=self.period_us)
        fresh = link.wait_for(SENSOR_FRAMES, t + self.sync_wait)
        if not fresh:
            # A lost Sync or sensor frame: ask once more, while the period allows.
            self.sync_retries += 1
            link.send("Sync", PeriodUs=self.period_us)
            fresh = link.wait_for(SENSOR_FRAMES, t + self.retry_wait)
        link.poll(0.0)
        f.t, f.fresh = t, fresh
        stop = link.take("EmergencyStop")
        f.cart_stop = None if stop is None else f"reason {int(stop[0]['Reason'])}"
        f.takeover = self._takeover(link.take("Session"), link.take("SessionAck"))
        f.encoder, f.imu = self.encoder.read(), self.imu.read()
        f.sensor_rx = self.imu.latest_rx if self.imu.latest_rx is not None else f.sensor_rx
        status = link.take("MotorStatusFront")
        if status is not None:
            f.motor_status_rx, f.motor_state = status[1], int(status[0]["State"])
        return f

    def _takeover(self, session, ack) -> Optional[str]:
        """Why this controller no longer holds the cart, from the session
        frames it did not send (it sees every frame on the bus): a Close of
        its session, or the cart's SessionAck that it accepted another's or
        closed this one. A refused Open of another controller changes nothing.
        (CAN has no authentication: this notices, it does not prevent.)"""
        ours = self.session_id
        if ours is None:
            return None
        if session is not None and int(session[0]["Command"]) == SESSION_COMMAND["Close"] \
                and int(session[0]["SessionId"]) == ours:
            return f"another node closed this controller's session {ours} (a Session Close it did not send)"
        if ack is not None:
            result, sid = int(ack[0]["Result"]), int(ack[0]["SessionId"])
            if result == SESSION_RESULT["Accepted"] and sid != ours:
                return f"the cart accepted another node's session {sid} while session {ours} held it"
            if result == SESSION_RESULT["Closed"] and sid == ours:
                return f"the cart closed session {ours} at another node's request"
        return None

    def write(self, command: np.ndarray, t: float) -> None:
        self.motor.command(command, t)
        self._writes += 1
        if self._writes % self.heartbeat_every == 0:
            self.link.send("HeartbeatController", State=RUNNING,
                           UptimeMs=int(max(0.0, t - self.t0) * 1000) % 2**32)

    def estop(self, reason: int, t: float) -> None:
        self.motor.stop(t)
        self.link.send("EmergencyStop", Reason=reason, Source=SOURCE_CONTROLLER)

    def stop_motors(self, t: float) -> None:
        self.motor.stop(t)
