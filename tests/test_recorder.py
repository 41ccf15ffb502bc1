"""The MCAP recorder: the background writer thread writes the same file as the
synchronous path, and a failure on that thread reaches the caller."""

import numpy as np
import pytest
from mcap.reader import make_reader

from cpsmc.build import build
from cpsmc.config import compose
from cpsmc.recorder import RunRecorder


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
