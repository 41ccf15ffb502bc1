"""Live view: a run's channels over Foxglove's WebSocket protocol while it runs.

``live=true`` (``pip install cpsmc[live]``, the Foxglove SDK) serves every
channel the run logs, with the same schemas and the very JSON that goes into
``run.mcap``, on ``ws://live.host:live.port`` (default 127.0.0.1:8765; only
loopback unless ``live.host`` says otherwise). In Foxglove: Open connection →
Foxglove WebSocket → that URL, then the layout ``foxglove/cpsmc.json``.

=====================  ==========================================================
key                    meaning
=====================  ==========================================================
live.enabled           ``live=true`` is short for ``live.enabled=true``
live.host, live.port   where the server listens (port 0: any free port, printed)
live.rate_hz           sim-time runs: at most this many messages per channel per
                       simulated second (a run computes far faster than a viewer
                       draws); wall-clock runs (hal=can, hal.clock=wall) stream
                       every logged message
live.wait_for_client_s wait up to this long for a viewer to subscribe before the
                       run starts (0: do not wait)
live.allow_remote      a ``live.host`` other than loopback (``0.0.0.0``, a LAN
                       address) is refused unless this is true: anyone who
                       reaches the port sees the run, there is no
                       authentication (a warning says so when it is allowed)
=====================  ==========================================================

``python -m cpsmc.live ws://127.0.0.1:8765`` is a headless viewer: it
subscribes to every channel and prints each topic's message rate (over SSH
on a lab machine, say; it needs the ``websockets`` package of the extra).

The server listens only once every channel exists (:meth:`LiveView.start`,
called by :func:`serve` after the recorder has added them): the SDK could
refuse a connecting viewer's subscription to a channel added meanwhile.

The messages are handed over by the recorder's writer thread right after
they are written to the log (:class:`cpsmc.io.recorder.RunRecorder`), one at a
time behind the writer's gate: the thread waits before each message while a
wall-clock period senses, computes and commands, so a burst of messages
never holds the loop off the interpreter. The log is byte for byte what it
is without a viewer (tested). Log times on the wire are the run's times from the moment
the server started (ns since the epoch), so Foxglove's clock reads the
wall-clock time of a hardware session.
"""

from __future__ import annotations

import argparse
import json
import socket
import struct
import sys
import threading
import time
from typing import Optional

import numpy as np

from cpsmc.common.errors import ConfigError, first_line

#: s a subscribed viewer gets, after the run, to receive its last messages: the
#: SDK sends from its own threads and has no flush, so too short a grace loses
#: a run's final events on a busy machine; the view waits this long only when
#: a viewer is subscribed.
CLOSE_GRACE_S = 2.0
#: Messages the SDK queues per viewer before it drops the oldest. Its default
#: (about a thousand) drops messages of a burst: a CAN run's frames reach the
#: view in blocks beside the other channels. tests/test_live.py sends a burst
#: of 10,000 that must arrive whole.
BACKLOG = 1 << 15
SUBSCRIBE_SETTLE_S = 0.3  # s: after a viewer's first subscription, for the rest of them
MESSAGE_HEADER_BYTES = 31  # an MCAP Message record: opcode, length, channel, sequence, two times


def check(live) -> None:
    """One-line refusals of the ``live`` keys (``live``: the typed ``config.live``)
    and of a missing SDK when enabled."""
    if not isinstance(live.host, str) or not live.host:
        raise ConfigError(f"live.host: must be a host name or address, got {live.host!r}")
    if live.enabled and not loopback(live.host) and not live.allow_remote:
        raise ConfigError(f"live.host: {live.host} is reachable from other machines and the live view has "
                          "no authentication; set live.allow_remote=true to serve there anyway")
    port = live.port
    if not (isinstance(port, int) and 0 <= port <= 65535):
        raise ConfigError(f"live.port: must be a port number 0..65535 (0: any free port), got {port!r}")
    if not live.rate_hz > 0:
        raise ConfigError(f"live.rate_hz: must be > 0 (messages per simulated second), got {live.rate_hz!r}")
    if not live.wait_for_client_s >= 0:
        raise ConfigError(f"live.wait_for_client_s: must be >= 0 (s), got {live.wait_for_client_s!r}")
    if live.enabled:
        try:
            import foxglove  # noqa: F401
        except ImportError:
            raise ConfigError("live: needs the Foxglove SDK: pip install 'cpsmc[live]'") from None


def loopback(host: str) -> bool:
    """``host`` is this machine only: localhost, 127.0.0.0/8 or ::1."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: what it resolves to is not ours to promise
        return False


def _listener():
    """A foxglove.ServerListener that notes the first subscription (its other
    callbacks are the protocol's defaults)."""
    import foxglove

    class Subscribed(foxglove.ServerListener):
        def __init__(self):
            self.event = threading.Event()

        def on_subscribe(self, client, channel) -> None:
            self.event.set()

    return Subscribed()


class LiveView:
    """The live server of one run. ``add_channel`` for every channel the log
    has, then ``publish_records`` / ``publish`` as the log writes them;
    ``close`` at the end. ``min_interval_s``: None streams everything, else
    at most one message per channel per that much run time."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, min_interval_s: Optional[float] = None,
                 name: str = "cpsmc"):
        import logging

        import foxglove

        # The SDK's own lines (server started, client connected) would go to
        # the console through Hydra's logging; the URL is said once, by open_live.
        logging.getLogger("foxglove").setLevel(logging.WARNING)
        check_free(host, port)
        self._foxglove = foxglove
        self.context = foxglove.Context()  # not the SDK's global one: nothing else logs into it
        self.listener = _listener()
        self.name, self.host, self.port = name, host, port
        self.server = None
        self.epoch_ns = time.time_ns()
        self.min_interval_ns = None if min_interval_s is None else int(round(min_interval_s * 1e9))
        self.gate: Optional[threading.Event] = None  # the log writer's: no sending while it is closed
        self._channels: dict[int, object] = {}
        self._next_ns: dict[int, int] = {}

    def start(self) -> None:
        """Start serving, once every channel exists (:meth:`add_channel`). A
        channel the SDK advertises while a viewer is still connecting can be
        refused to that viewer's subscription ("unknown channel"), which lost
        whole topics for a viewer on a busy machine; a server whose channels
        are all there before it listens has no such window."""
        try:
            self.server = self._foxglove.start_server(
                name=self.name, host=self.host, port=self.port, context=self.context,
                server_listener=self.listener, message_backlog_size=BACKLOG)
        except Exception as exc:  # the SDK's error for a port in use, a bad address
            raise ConfigError(f"live.port: cannot serve on {self.host}:{self.port} ({exc})") from None
        self.port = self.server.port
        self.epoch_ns = time.time_ns()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def add_channel(self, channel_id: int, topic: str, schema: dict) -> None:
        """Mirror the log's channel ``channel_id`` (JSON messages, JSON Schema);
        only before :meth:`start`."""
        if self.server is not None:
            raise RuntimeError(f"live view: channel {topic} added after the server started (see LiveView.start)")
        fg = self._foxglove
        self._channels[channel_id] = fg.Channel(
            topic, schema=fg.Schema(name=schema.get("title", topic), encoding="jsonschema",
                                    data=json.dumps(schema).encode()),
            message_encoding="json", context=self.context)
        self._next_ns[channel_id] = 0

    def wait_for_client(self, timeout_s: float) -> bool:
        """Block until a viewer subscribes to a channel, at most ``timeout_s``,
        then ``SUBSCRIBE_SETTLE_S`` more: a viewer subscribes to its panels'
        topics one after another, and a sim-time run would be over before
        the last of them."""
        if timeout_s <= 0:
            return False
        if not self.listener.event.wait(timeout_s):
            return False
        time.sleep(SUBSCRIBE_SETTLE_S)
        return True

    def _keep(self, channel_id: int, log_times: np.ndarray) -> np.ndarray:
        """Indices of the messages to send: all, or the first of every interval."""
        if self.min_interval_ns is None:
            return np.arange(len(log_times))
        keep = []
        next_ns = self._next_ns[channel_id]
        for i, t in enumerate(log_times.tolist()):
            if t >= next_ns:
                keep.append(i)
                next_ns = t + self.min_interval_ns
        self._next_ns[channel_id] = next_ns
        return np.asarray(keep, dtype=np.int64)

    def publish_records(self, channel_id: int, blob: bytes, log_times: np.ndarray, offsets: np.ndarray) -> None:
        """Send MCAP Message records (a block as the log writer appends it)."""
        channel = self._channels.get(channel_id)
        if channel is None or len(log_times) == 0:
            return
        ends = np.append(offsets[1:], len(blob))
        view = memoryview(blob)
        gate = self.gate
        for i in self._keep(channel_id, log_times).tolist():
            if gate is not None:
                gate.wait()  # a wall-clock period is sensing, computing, commanding: let it
            channel.log(bytes(view[offsets[i] + MESSAGE_HEADER_BYTES:ends[i]]),
                        log_time=self.epoch_ns + int(log_times[i]))

    def publish(self, channel_id: int, payload: bytes, t_ns: int) -> None:
        """Send one message (events, the metrics): never thinned out."""
        channel = self._channels.get(channel_id)
        if channel is not None:
            channel.log(payload, log_time=self.epoch_ns + int(t_ns))

    def close(self) -> None:
        """Stop the server; a subscribed viewer first gets ``CLOSE_GRACE_S`` to
        receive the last messages (the final event and the metrics)."""
        if self.server is None:
            return
        if self.listener.event.is_set():
            time.sleep(CLOSE_GRACE_S)
        try:
            self.server.stop()
        except Exception:  # already stopped: nothing to release
            pass


def check_free(host: str, port: int) -> None:
    """A one-line refusal, before anything is built, when ``host:port`` cannot
    be served (a port in use, an address not on this machine); port 0 is
    always free. The SDK binds with address reuse, so the probe does too."""
    if port == 0:
        return
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        family, _, _, _, address = infos[0]
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            probe.bind(address)
    except OSError as exc:
        raise ConfigError(f"live.port: cannot serve on {host}:{port} ({exc.strerror or exc})") from None


def open_live(config) -> Optional[LiveView]:
    """The run's live view if ``live.enabled``, not serving yet: add the
    channels, then :func:`serve` (``config``: the run's typed config)."""
    live = config.live
    if not live.enabled:
        return None
    if not loopback(live.host):
        print(f"warning: live.host={live.host}: the live view is open to every machine that reaches "
              f"port {live.port}, without authentication (live.allow_remote=true)", file=sys.stderr)
    return LiveView(live.host, live.port, None if _wall_clock(config) else 1.0 / live.rate_hz)


def _wall_clock(config) -> bool:
    from cpsmc.hal import runs_on_wall_clock

    return runs_on_wall_clock(config.hal.name, getattr(config.hal, "clock", None))


def serve(view: LiveView, config) -> None:
    """Start ``view`` (every channel added) and announce it on stderr."""
    view.start()
    rate = config.live.rate_hz
    mode = "every message" if _wall_clock(config) else f"at most {rate:g} messages/s of simulated time per channel"
    print(f"live: {view.url} (Foxglove: Open connection → Foxglove WebSocket; {mode})", file=sys.stderr,
          flush=True)


class FoxgloveClient:
    """The viewer's side of Foxglove's WebSocket protocol (subprotocol
    ``foxglove.sdk.v1``), enough to list the advertised channels, subscribe
    and receive messages. A context manager; needs ``websockets``."""

    def __init__(self, url: str, open_timeout: float = 10.0):
        from websockets.sync.client import connect

        self._connection = connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=open_timeout)
        self.channels: dict[str, dict] = {}
        self.subscriptions: dict[int, str] = {}
        self.status: list[str] = []  # the server's status messages (a refused subscription, say)

    def __enter__(self) -> "FoxgloveClient":
        self.ws = self._connection.__enter__()
        return self

    def __exit__(self, *exc):
        return self._connection.__exit__(*exc)

    def _read(self, timeout: float):
        """One frame: (topic, receive time ns, payload bytes) for a message, None otherwise."""
        msg = self.ws.recv(timeout=timeout)
        if isinstance(msg, str):
            data = json.loads(msg)
            if data.get("op") == "advertise":
                self.channels.update({c["topic"]: c for c in data["channels"]})
            elif data.get("op") == "status":
                self.status.append(str(data.get("message")))
            return None
        if msg[0] == 0x01:  # MessageData: opcode, subscription id (u32), receive time (u64), payload
            sub, t_ns = struct.unpack_from("<IQ", msg, 1)
            return self.subscriptions.get(sub), t_ns, msg[13:]
        return None

    def wait_for(self, topics, timeout: float = 20.0) -> None:
        """Read until every topic in ``topics`` is advertised (TimeoutError otherwise)."""
        deadline = time.monotonic() + timeout
        while not set(topics) <= set(self.channels):
            self._read(max(0.01, deadline - time.monotonic()))

    def subscribe(self, topics) -> None:
        subs = []
        for topic in topics:
            sid = len(self.subscriptions) + 1
            subs.append({"id": sid, "channelId": self.channels[topic]["id"]})
            self.subscriptions[sid] = topic
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def messages(self, timeout: float = 60.0, on_message=None) -> list:
        """(topic, receive time ns, payload dict) of every message until the
        server closes or ``timeout`` s pass; ``on_message(topic)`` per message."""
        out = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                got = self._read(max(0.01, deadline - time.monotonic()))
            except Exception:  # the server closed at the run's end (or the timeout)
                break
            if got is not None:
                out.append((got[0], got[1], json.loads(got[2])))
                if on_message is not None:
                    on_message(got[0])
        return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cpsmc.live",
                                     description="Watch a live cpsmc run headless: message rates per topic.")
    parser.add_argument("url", nargs="?", default="ws://127.0.0.1:8765")
    parser.add_argument("--seconds", type=float, default=3600.0, help="stop after this long (s)")
    args = parser.parse_args(argv)
    if not args.url.startswith(("ws://", "wss://")):
        print(f"error: {args.url}: not a live view's address; give the ws://host:port the run printed "
              "(live: ws://...)", file=sys.stderr)
        return 2
    from websockets.exceptions import WebSocketException

    try:
        with FoxgloveClient(args.url) as client:
            client.wait_for(["/run/metrics"], timeout=10.0)
            client.subscribe(sorted(client.channels))
            counts: dict[str, int] = {}
            last = [time.monotonic()]

            def tick(topic):
                counts[topic] = counts.get(topic, 0) + 1
                now = time.monotonic()
                if now - last[0] >= 1.0:
                    rates = "  ".join(f"{t} {n / (now - last[0]):.0f}/s" for t, n in sorted(counts.items()))
                    print(rates, flush=True)
                    counts.clear()
                    last[0] = now

            got = client.messages(timeout=args.seconds, on_message=tick)
    except (OSError, TimeoutError, WebSocketException) as exc:
        print(f"error: {args.url}: no live view there ({first_line(exc)})", file=sys.stderr)
        return 1
    except ValueError as exc:  # (an address that is none: a port out of range, say)
        print(f"error: {args.url}: not a live view's address ({first_line(exc)})", file=sys.stderr)
        return 2
    for topic, _, payload in got:
        if topic == "/run/metrics":
            print(f"run ended: {payload.get('status')}")
    return 0
