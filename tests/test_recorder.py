"""The MCAP recorder: the background writer thread writes the same file as the
synchronous path, and a failure on that thread reaches the caller."""

import numpy as np
import pytest
from mcap.reader import make_reader

from cpsmc.config.build import build
from cpsmc.config.compose import compose
from cpsmc.io import mcap_private
from cpsmc.io.recorder import RunRecorder


def _messages(path):
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.sequence, m.data)
                for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def _record(path, background):
    exp = build(compose(["controller=sta", "scenario=disturbance", "duration=2.5"]))
    with RunRecorder(path, "x: 1\n", [], 0, events=[(1.0, "e", "d")], background=background) as rec:
        result = exp.run(sink=rec.write_rows)
        rec.close(result.metrics)
    return result


def test_background_writer_writes_the_same_messages(tmp_path):
    _record(tmp_path / "bg.mcap", True)
    _record(tmp_path / "sync.mcap", False)
    bg, sync = _messages(tmp_path / "bg.mcap"), _messages(tmp_path / "sync.mcap")
    assert len(bg) > 5000
    assert bg == sync


def test_without_mcaps_internals_the_public_path_writes_the_same_messages(tmp_path, monkeypatch):
    assert mcap_private._has_writer_internals()  # the installed mcap has them: the fast path is the default
    _record(tmp_path / "fast.mcap", False)
    monkeypatch.setattr(mcap_private.BatchWriter, "fast", False)  # an mcap without them: add_message per record
    _record(tmp_path / "public.mcap", False)
    with open(tmp_path / "public.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    fast, public = _messages(tmp_path / "fast.mcap"), _messages(tmp_path / "public.mcap")
    assert len(public) > 5000 and public == fast
    assert summary.statistics.message_count == len(public)


@pytest.mark.parametrize("owner,name", [
    *(("writer", n) for n in mcap_private._WRITER_INTERNALS),
    *(("builder", n) for n in mcap_private._BUILDER_INTERNALS),
    *(("statistics", n) for n in mcap_private._STATISTICS_FIELDS),
    ("record writer", "count"), ("message indices", "get"),
    *(("MessageIndex", n) for n in mcap_private._INDEX_FIELDS)])
def test_an_mcap_lacking_any_internal_the_fast_path_fills_gets_the_public_path(monkeypatch, owner, name):
    import dataclasses

    from mcap.records import MessageIndex

    class Without:
        """An object that has what ``inner`` has but ``name``."""

        def __init__(self, inner):
            self.inner = inner

        def __getattr__(self, attr):
            if attr == name:
                raise AttributeError(attr)
            return getattr(self.inner, attr)

    class Older(mcap_private.Writer):  # an mcap whose Writer lacks that one attribute
        started = False

        def start(self, *args, **kwargs):
            super().start(*args, **kwargs)
            builder = self._Writer__chunk_builder
            if owner == "writer":
                self.started = True  # from now on it has no such attribute
            elif owner in ("builder", "statistics"):
                delattr(builder if owner == "builder" else self._Writer__statistics, name)
            elif owner == "record writer":
                builder.record_writer = Without(builder.record_writer)
            elif owner == "message indices":
                builder.message_indices = Without(builder.message_indices)

        def __getattribute__(self, attr):
            if attr == name and object.__getattribute__(self, "started"):
                raise AttributeError(attr)
            return super().__getattribute__(attr)

    monkeypatch.setattr(mcap_private, "Writer", Older)
    if owner == "MessageIndex":  # a MessageIndex record of other fields
        fields = [(f.name, f.type) for f in dataclasses.fields(MessageIndex) if f.name != name]
        monkeypatch.setattr(mcap_private, "MessageIndex", dataclasses.make_dataclass("MessageIndex", fields))
    assert mcap_private._has_writer_internals() is False


def test_a_failure_on_the_writer_thread_reaches_the_caller(tmp_path):
    rec = RunRecorder(tmp_path / "x.mcap", "x: 1\n", [], 0)
    rec.state.columns = [99]  # an invalid column: encoding fails on the worker
    rows = np.zeros((4, 13))
    rec.write_rows(rows)
    with pytest.raises(RuntimeError, match="log: writing .*x.mcap failed"):
        for _ in range(10):  # the error surfaces on a later call or at close
            rec.write_rows(rows)
        rec.close()
    rec.close()  # closing twice is harmless


def test_fast_read_back_equals_mcaps_reader_and_falls_back_on_a_truncated_file(tmp_path):
    import json

    from cpsmc.io.mcapread import read_json_topics
    from cpsmc.analysis.report import load_trajectory

    _record(tmp_path / "run.mcap", True)
    topics = ["/cartpole/state", "/controller/control", "/scenario/events"]
    fast = read_json_topics(tmp_path / "run.mcap", topics)
    slow = {t: [] for t in topics}
    for topic, _, _, data in _messages(tmp_path / "run.mcap"):
        if topic in slow:
            slow[topic].append(json.loads(data))
    assert fast == slow and len(fast["/cartpole/state"]) > 2000
    full = load_trajectory(tmp_path / "run.mcap")
    cut = tmp_path / "cut.mcap"
    data = (tmp_path / "run.mcap").read_bytes()
    cut.write_bytes(data[: len(data) // 2])  # as a SIGKILL would leave it: no summary
    assert read_json_topics(cut, topics) is None
    partial = load_trajectory(cut)
    n = len(partial["state.t"])
    assert 0 < n < len(full["state.t"])
    assert np.array_equal(partial["state.theta"], full["state.theta"][:n])


def test_can_frames_are_encoded_within_the_callers_deadline_and_read_back_whole(tmp_path):
    import json
    frames = [(10.0 + 0.001 * i, "tx" if i % 2 else "rx", 0x100 + i % 3, bytes([i % 256] * 8),
               "MotorCommandFront", {"Voltage": 0.5 * i, "Enable": 1}) for i in range(50)]
    frames.append((10.06, "rx", 0x555, bytes(8), None, "unknown_id"))
    pending = list(frames)
    with RunRecorder(tmp_path / "f.mcap", "x: 1", [], 0) as rec:
        log = rec.can_frames()
        log.t0 = 10.0
        log.encode(pending, deadline=0.0)  # past its deadline: one frame, so it always advances
        assert len(pending) == len(frames) - 1
        log.flush()
        log.encode(pending)  # no deadline: all of them
        assert pending == []
        log.flush()
    with open(tmp_path / "f.mcap", "rb") as f:
        got = [(m.log_time, json.loads(m.data)) for _, _, m in make_reader(f).iter_messages(topics=["/can/frames"])]
    assert len(got) == len(frames)
    for (log_time, msg), (t, direction, fid, data, name, info) in zip(got, frames):
        assert msg["t"] == pytest.approx(t - 10.0) and log_time == round((t - 10.0) * 1e9)
        assert (msg["direction"], msg["id"], msg["data"], msg["name"]) == (direction, fid, data.hex(), name)
    assert got[0][1]["signals"] == {"Voltage": 0.0, "Enable": 1.0}
    assert got[-1][1]["rejected"] == "unknown_id" and got[-1][1]["signals"] == {}


def test_the_writer_thread_waits_while_the_gate_is_closed(tmp_path):
    import time
    from cpsmc.numerics import kernels
    path = tmp_path / "g.mcap"
    rec = RunRecorder(path, "x: 1\n", [], 0)
    size_open = path.stat().st_size
    rows = np.zeros((50, kernels.N_LOG))
    rows[:, kernels.L_T] = np.arange(50) * 1e-3
    rec.gate.clear()  # a wall-clock loop is inside a period
    rec.write_rows(rows)
    time.sleep(0.3)
    assert path.stat().st_size == size_open  # nothing written meanwhile
    rec.gate.set()
    deadline = time.monotonic() + 10
    while path.stat().st_size == size_open and time.monotonic() < deadline:
        time.sleep(0.01)
    assert path.stat().st_size > size_open
    rec.close()
    assert sum(1 for t, *_ in _messages(path) if t == "/cartpole/state") == 50
