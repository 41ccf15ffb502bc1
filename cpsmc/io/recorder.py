"""MCAP run logs that Foxglove opens and plots as they are.

Every channel carries JSON messages described by a JSON Schema; the log time
of a message is the *simulated* time of what it records (ns). Chunks are
zstd-compressed and the file is flushed after every segment of the run.
Encoding, compression and writing run on a background thread
(``background=True``, the default) while the compiled simulation, which
releases the GIL, computes the next segment; a new segment is handed over
only once the previous one is on disk (``OUTSTANDING_SEGMENTS`` = 1), so a
slow disk slows the run rather than growing memory or what a crash loses.
The loops hand over a segment every ``log.segment_s / 2``: a crash (SIGKILL)
loses the segment being computed and the one being written, at most
``log.segment_s`` (1 s) of the run, at any log rate.

=====================  ==================================================
topic                  fields (units)
=====================  ==================================================
/cartpole/state        t (s), theta (rad), dtheta (rad/s), y (m),
                       dy (m/s), f_ext (external force on the cart, N)
/controller/control    t, u (N), u_eq (m/s²), u_sw (m/s²), sigma (m/s),
                       u_avg (mean u since the previous message, N: no
                       aliasing of chattering), then the controller's own
                       state by its ``state_names`` (ASTA: u2, alpha, beta)
/drivetrain/motors     (plant=pymunk) t, V_front, V_rear (V), i_front,
                       i_rear (A), saturated (axles clamped), slip_front,
                       slip_rear (wheel rim minus ground speed, m/s)
/scenario/events       t, kind, detail: scenario events, periods a
                       wall-clock loop skipped (``skipped``), the run's end
/run/metrics           the metrics of ``metrics.json``, once, at the end
/can/frames            (hal=can) every frame sent and received: t (s),
                       direction, id, data (hex), name, signals, rejected
=====================  ==================================================

CAN frames are turned into MCAP records by :class:`CanFrameLog` in the
thread that calls it: the wall-clock loop does it in the idle end of each
period, so the writer thread never holds the GIL for per-frame Python work
while a 1 kHz loop waits for it. For the same reason the writer thread
works only while :attr:`RunRecorder.gate` is open: a wall-clock loop closes
it from each period's start until its command is out (open otherwise).

Metadata ``cpsmc``: the resolved config (YAML), the overrides, the cpsmc
version and git commit, the seed. Attachment: ``config.yaml``.

A :class:`cpsmc.io.live.LiveView` given as ``live`` gets every channel and,
from the writer thread, every message right after it is written (the same
encoded JSON; the log is unchanged by it).
"""

from __future__ import annotations

import bisect
import json
import math
import queue
import struct
import subprocess
import threading
import time
from pathlib import Path
from typing import Iterable, Optional

import numpy as np
from mcap.opcode import Opcode
from mcap.writer import CompressionType, Writer

from cpsmc import __version__
from cpsmc.common.resources import PACKAGE
from cpsmc.io import jsonfast
from cpsmc.io.mcap_private import BatchWriter
from cpsmc.numerics import kernels

NS = 1_000_000_000
OUTSTANDING_SEGMENTS = 1  # row segments handed over but not yet on disk


def _number(description: str) -> dict:
    return {"type": ["number", "null"], "description": description}


def _fields(*names: str) -> tuple[list, list]:
    """(name, description) pairs and log columns of the named kernels.LOG_LAYOUT entries."""
    layout = dict(kernels.LOG_LAYOUT)
    return [(n, layout[n]) for n in names], [kernels.LOG_COLUMNS.index(n) for n in names]


STATE_FIELDS, STATE_COLUMNS = _fields("t", "theta", "dtheta", "y", "dy", "f_ext")
CONTROL_FIELDS, CONTROL_COLUMNS = _fields("t", "u", "u_eq", "u_sw", "sigma", "u_avg")


def object_schema(title: str, fields: list[tuple[str, str]]) -> dict:
    return {
        "title": title,
        "type": "object",
        "properties": {name: _number(desc) for name, desc in fields},
        "required": [name for name, _ in fields],
        "additionalProperties": False,
    }


EVENT_SCHEMA = {
    "title": "cpsmc.Event",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "simulated time, s"},
        "kind": {"type": "string"},
        "detail": {"type": "string"},
    },
    "required": ["t", "kind", "detail"],
    "additionalProperties": False,
}
FRAME_SCHEMA = {
    "title": "cpsmc.CanFrame",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "run time, s"},
        "direction": {"type": "string", "enum": ["tx", "rx"]},
        "id": {"type": "integer", "description": "arbitration id"},
        "data": {"type": "string", "description": "payload, hex"},
        "name": {"type": ["string", "null"], "description": "DBC message, null if rejected"},
        "signals": {"type": "object", "description": "decoded signals (hil/cart.dbc)"},
        "rejected": {"type": ["string", "null"], "description": "why the frame was rejected"},
    },
    "required": ["t", "direction", "id", "data", "name", "signals", "rejected"],
    "additionalProperties": False,
}
METRICS_SCHEMA = {"title": "cpsmc.Metrics", "type": "object", "required": ["status"],
                  "properties": {"status": {"type": "string"},
                                 "ise": _number("∫θ² dt, rad²·s"), "iae": _number("∫|θ| dt, rad·s"),
                                 "energy": _number("∫u² dt, N²·s"),
                                 "loop": {"type": "object",
                                          "description": "wall-clock runs: deadlines, jitter, latency, "
                                                         "the backend's counts"}}}


def git_commit() -> str:
    """The commit of the checkout cpsmc runs from (+ "-dirty"), or "unknown"."""
    root = PACKAGE.parent
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return head + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class _TableChannel:
    """One channel whose messages are columns of the run log."""

    def __init__(self, writer: Writer, topic: str, title: str, fields, columns):
        self.topic = topic
        schema = object_schema(title, fields)
        schema_id = writer.register_schema(title, "jsonschema", json.dumps(schema).encode())
        self.id = writer.register_channel(topic, "json", schema_id)
        self.fields = [name for name, _ in fields]
        self.columns = columns
        self.keys, self.key_offsets = jsonfast.key_table(self.fields)
        self.record_bound = jsonfast.max_record_bytes(self.fields)
        self.schema = schema

    def encode(self, rows: np.ndarray, seq0: int) -> tuple[bytes, np.ndarray, np.ndarray]:
        """The Message records of ``rows``: (blob, log times, offsets)."""
        block = np.ascontiguousarray(rows[:, self.columns])
        times = np.rint(rows[:, kernels.L_T] * NS).astype(np.int64)
        buf = np.empty(len(block) * self.record_bound, dtype=np.uint8)
        offsets = np.empty(len(block), dtype=np.int64)
        size = jsonfast.encode_records(block, self.keys, self.key_offsets, times, self.id, seq0,
                                       buf, offsets)
        return buf[:size].tobytes(), times, offsets

    def write(self, writer: BatchWriter, rows: np.ndarray, seq0: int, live=None) -> int:
        block = self.encode(rows, seq0)
        writer.add_records(self.id, *block)
        if live is not None:
            live.publish_records(self.id, *block)
        return len(rows)


_MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # MCAP Message: opcode, length, channel, sequence, 2 times


#: With a live view, encoded frames go to the writer (and the view) every this
#: many (about 0.15 s at 100 Hz), not only once per logged segment: a second's
#: frames in one block at a run's end did not all reach a busy viewer before
#: the view closed.
LIVE_FLUSH_FRAMES = 100


class CanFrameLog:
    """CAN frames (:attr:`cpsmc.hal.can.cart.CanLink.frames` tuples) → /can/frames.

    :meth:`encode` turns frames into finished MCAP Message records, in the
    caller's thread and within a deadline; :meth:`flush` hands what is
    encoded to the recorder (its writer thread appends it as one block)."""

    def __init__(self, recorder: "RunRecorder", channel_id: int):
        self.recorder, self.channel_id = recorder, channel_id
        self.t0 = 0.0  # loop clock time of the run's start
        self.sequence = 0
        self._blob = bytearray()
        self._times: list[int] = []
        self._offsets: list[int] = []

    def encode(self, frames: list, deadline: float = math.inf, clock=time.perf_counter) -> None:
        """Encode and remove frames from the front of ``frames`` until the
        list is empty or ``clock()`` passes ``deadline``."""
        done = 0
        for t, direction, fid, data, name, info in frames:
            if done and clock() >= deadline:
                break
            rel = max(0.0, t - self.t0)
            t_ns = int(round(rel * NS))
            payload = json.dumps({
                "t": rel, "direction": direction, "id": fid, "data": data.hex(), "name": name,
                "signals": {} if name is None else {k: float(v) for k, v in info.items()},
                "rejected": info if name is None else None}).encode()
            self._offsets.append(len(self._blob))
            self._times.append(t_ns)
            self._blob += _MESSAGE_HEADER.pack(Opcode.MESSAGE, 22 + len(payload), self.channel_id,
                                               self.sequence, t_ns, t_ns)
            self._blob += payload
            self.sequence += 1
            done += 1
        del frames[:done]
        if self.recorder.live is not None and len(self._times) >= LIVE_FLUSH_FRAMES:
            self.flush()  # a live view gets the frames as they come, not a second's worth at once

    def flush(self) -> None:
        """Give the encoded records to the recorder."""
        if not self._times:
            return
        block = (self.channel_id, bytes(self._blob), np.array(self._times, dtype=np.int64),
                 np.array(self._offsets, dtype=np.int64))
        self._blob, self._times, self._offsets = bytearray(), [], []
        self.recorder.write_records(*block)


class RunRecorder:
    """Writes one run's ``run.mcap``. Use as a context manager, or call
    :meth:`close` (finalises the file) when the run ends, however it ends."""

    def __init__(self, path: str | Path, config_yaml: str, overrides: Iterable[str], seed: int,
                 events: Optional[list[tuple[float, str, str]]] = None,
                 extra_metadata: Optional[dict] = None, background: bool = True,
                 extra_channels: Iterable[tuple[str, str, tuple, int]] = (),
                 control_state: Iterable[tuple[str, str]] = (), live=None):
        self.path = Path(path)
        self.live = live
        self._frames: Optional[CanFrameLog] = None
        self._stream = open(self.path, "wb")
        self.writer = BatchWriter(self._stream, compression=CompressionType.ZSTD, chunk_size=4 * 1024 * 1024)
        self.writer.start(profile="", library=f"cpsmc {__version__}")
        meta = {
            "config": config_yaml,
            "overrides": json.dumps(list(overrides)),
            "cpsmc_version": __version__,
            "git_commit": git_commit(),
            "seed": str(seed),
            "created_unix_s": f"{time.time():.3f}",
        }
        meta.update({k: str(v) for k, v in (extra_metadata or {}).items()})
        self.writer.add_metadata("cpsmc", meta)
        now = time.time_ns()
        self.writer.add_attachment(now, 0, "config.yaml", "application/yaml", config_yaml.encode())
        self.state = _TableChannel(self.writer, "/cartpole/state", "cpsmc.CartPoleState",
                                   STATE_FIELDS, STATE_COLUMNS)
        control_state = list(control_state)  # log columns from kernels.N_LOG on
        self.control = _TableChannel(self.writer, "/controller/control", "cpsmc.Control",
                                     CONTROL_FIELDS + control_state,
                                     CONTROL_COLUMNS + [kernels.N_LOG + i for i in range(len(control_state))])
        self.tables = [self.state, self.control]
        for topic, title, fields, first in extra_channels:
            # A plant's or an observer's own columns (closed_loop.log_channels).
            columns = [kernels.L_T] + [first + i for i in range(len(fields))]
            self.tables.append(_TableChannel(self.writer, topic, title,
                                             [("t", "simulated time, s"), *fields], columns))
        ev_schema = self.writer.register_schema("cpsmc.Event", "jsonschema",
                                                json.dumps(EVENT_SCHEMA).encode())
        self.events_id = self.writer.register_channel("/scenario/events", "json", ev_schema)
        m_schema = self.writer.register_schema("cpsmc.Metrics", "jsonschema",
                                               json.dumps(METRICS_SCHEMA).encode())
        self.metrics_id = self.writer.register_channel("/run/metrics", "json", m_schema)
        if live is not None:
            for table in self.tables:
                live.add_channel(table.id, table.topic, table.schema)
            live.add_channel(self.events_id, "/scenario/events", EVENT_SCHEMA)
            live.add_channel(self.metrics_id, "/run/metrics", METRICS_SCHEMA)
        self._pending = sorted(events or [])
        self._pending_lock = threading.Lock()  # the loop adds events while the writer thread takes them
        self._seq = 0
        self._last_t = 0.0
        self._closed = False
        self.writer.flush()  # the header is on disk from here on
        for table in self.tables:
            # numba loads the compiled encoder on first use (and compiles it on a
            # fresh checkout): now, not at the first segment of a
            # wall-clock run, where it would hold the GIL and stall the loop
            table.encode(np.zeros((1, max(table.columns) + 1)), 0)
        self._error: Optional[BaseException] = None
        self._failed = False  # after a failure the worker drops what is still queued
        self.gate = threading.Event()  # the writer thread works while it is set
        self.gate.set()
        if live is not None:
            live.gate = self.gate
        self._queue: Optional[queue.Queue] = None
        self._slots = threading.Semaphore(OUTSTANDING_SEGMENTS)
        if background:
            self._queue = queue.Queue()
            self._worker = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
            self._worker.start()

    def _drain(self) -> None:
        """Background thread: write queued segments until the ``None`` sentinel."""
        while True:
            rows = self._queue.get()
            if rows is None:
                return
            try:
                if not self._failed:
                    self.gate.wait()
                    if isinstance(rows, tuple):
                        self._write_records(*rows)
                    else:
                        self._write_segment(rows)
            except BaseException as exc:  # re-raised once in the caller's thread
                self._failed = True
                self._error = exc
            finally:
                if not isinstance(rows, tuple):
                    self._slots.release()  # this row segment is on disk (or dropped after a failure)

    def _raise_worker_error(self) -> None:
        if self._error is not None:
            error, self._error = self._error, None
            raise RuntimeError(f"log: writing {self.path} failed: {error}") from error

    def attach(self, name: str, media_type: str, data: bytes) -> None:
        """An attachment (the DBC of a CAN run)."""
        now = time.time_ns()
        self.writer.add_attachment(now, 0, name, media_type, data)

    def can_frames(self) -> CanFrameLog:
        """The /can/frames channel of a CAN run (call before the run starts;
        later calls return the same one)."""
        if self._frames is not None:
            return self._frames
        schema = self.writer.register_schema("cpsmc.CanFrame", "jsonschema", json.dumps(FRAME_SCHEMA).encode())
        channel_id = self.writer.register_channel("/can/frames", "json", schema)
        if self.live is not None:
            self.live.add_channel(channel_id, "/can/frames", FRAME_SCHEMA)
        self._frames = CanFrameLog(self, channel_id)
        return self._frames

    def write_records(self, channel_id: int, blob: bytes, log_times: np.ndarray, offsets: np.ndarray) -> None:
        """Pre-encoded Message records of one channel (:class:`CanFrameLog`),
        written on the background thread like the rows."""
        if self._queue is None:
            self._write_records(channel_id, blob, log_times, offsets)
            return
        self._raise_worker_error()
        self._queue.put((channel_id, blob, log_times, offsets))

    def _write_records(self, channel_id: int, blob: bytes, log_times: np.ndarray, offsets: np.ndarray) -> None:
        self.writer.add_records(channel_id, blob, log_times, offsets)
        if self.live is not None:
            self.live.publish_records(channel_id, blob, log_times, offsets)

    def event(self, t: float, kind: str, detail: str) -> None:
        t_ns = int(round(t * NS))
        data = json.dumps({"t": t, "kind": kind, "detail": detail}).encode()
        self.writer.add_message(self.events_id, t_ns, data, t_ns, self._seq)
        self._seq += 1
        if self.live is not None:
            self.live.publish(self.events_id, data, t_ns)

    def event_later(self, t: float, kind: str, detail: str) -> None:
        """An event at log time ``t`` (s), written with the first segment
        that reaches ``t`` (callable from any thread)."""
        with self._pending_lock:
            bisect.insort(self._pending, (t, kind, detail))

    def skipped(self, t: float, periods: int) -> None:
        """The loop woke ``periods`` periods late and resumes at ``t`` (s): a
        ``skipped`` event, so a reader of the log tells a stall from lost data."""
        self.event_later(t, "skipped", f"{periods} period(s) before this time not run (the loop woke late)")

    def write_rows(self, rows: np.ndarray) -> None:
        """Write a segment of log rows (``kernels.L_*``) and flush it to disk
        (on the background thread if there is one; ``rows`` must not be
        modified afterwards)."""
        if len(rows) == 0:
            return
        if self._queue is None:
            self._write_segment(rows)
            return
        self._raise_worker_error()
        self._slots.acquire()  # the previous segment is on disk first (module docstring)
        self._raise_worker_error()
        self._queue.put(rows)

    def _write_segment(self, rows: np.ndarray) -> None:
        t_last = float(rows[-1, kernels.L_T])
        with self._pending_lock:
            due = []
            # (a row's time and an event's come from different sums of periods: 1e-9 s of slack)
            while self._pending and self._pending[0][0] <= t_last + 1e-9:
                due.append(self._pending.pop(0))
        for event in due:
            self.event(*event)
        for table in self.tables:
            self.gate.wait()
            self._seq += table.write(self.writer, rows, self._seq, self.live)
        self._last_t = t_last
        self.gate.wait()
        self.writer.flush()

    def close(self, metrics: Optional[dict] = None) -> None:
        """Write the final event and metrics, and finalise the file (summary, index)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.gate.set()
            if self._queue is not None:
                self._queue.put(None)
                self._worker.join()
                self._raise_worker_error()
            with self._pending_lock:  # events after the last row (a skip in the last periods)
                late, self._pending = [e for e in self._pending if e[1] == "skipped"], []
            for event in late:
                self.event(*event)
            if metrics is not None:
                t = float(metrics.get("duration_s") or self._last_t)
                self.event(t, "end", f"status {metrics.get('status')}")
                t_ns = int(round(t * NS))
                data = json.dumps(metrics, allow_nan=False, default=str).encode()
                self.writer.add_message(self.metrics_id, t_ns, data, t_ns, self._seq)
                if self.live is not None:
                    self.live.publish(self.metrics_id, data, t_ns)
            self.writer.finish()
        finally:
            self._stream.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
