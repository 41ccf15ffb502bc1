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
from cpsmc.hal.protocol import CartProtocol, FrameRejected
from cpsmc.hal.sensors import EncoderReading, ImuReading

AXLE_COMMANDS = ("MotorCommandFront", "MotorCommandRear")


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
        from cpsmc.hal.unixbus import UnixDatagramBus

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

    def _accept(self, msg: can.Message, now: float) -> Optional[str]:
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
        return name

    def poll(self, timeout: float = 0.0) -> list[str]:
        """Handle every frame waiting (waiting up to ``timeout`` s for the
        first); returns the names of the valid ones."""
        names = []
        msg = self.bus.recv(timeout)
        while msg is not None:
            if not msg.is_error_frame and not msg.is_remote_frame:
                name = self._accept(msg, self.clock())
                if name:
                    names.append(name)
            msg = self.bus.recv(0.0)
        return names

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
    """Both axles' voltage commands, one frame each."""

    def __init__(self, link: CanLink, V_max: float):
        super().__init__("can_motor", len(AXLE_COMMANDS), V_max)
        self.link = link
        self.enabled = True

    def _write(self, volts: np.ndarray) -> None:
        for name, v in zip(AXLE_COMMANDS, volts):
            self.link.send(name, Voltage=float(v), Enable=int(self.enabled))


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
