"""live=true: a run's channels over Foxglove's WebSocket protocol, received
by a real WebSocket client while the run runs; the log is unchanged by it."""

import json
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

pytest.importorskip("foxglove")
pytest.importorskip("websockets")

from cpsmc.io.live import FoxgloveClient  # noqa: E402
from tests.conftest import cli_in_process, cli_refusal  # noqa: E402
from tests.wallclock import once_more_after_a_stall  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
RUN = [sys.executable, str(ROOT / "experiments" / "run.py")]


def start_live_run(tmp_path, *overrides):
    """A run with live=true on a free port, waiting for a viewer; returns (process, url)."""
    proc = subprocess.Popen([*RUN, *overrides, "live=true", "live.port=0", "live.wait_for_client_s=30",
                             f"hydra.run.dir={tmp_path}"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    lines = []
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r"live: (ws://\S+)", line)
        if m:
            # Keep draining stderr so the run never blocks on a full pipe.
            threading.Thread(target=proc.stderr.read, daemon=True).start()
            return proc, m.group(1)
    proc.kill()
    raise AssertionError("the run never announced its live view:\n" + "".join(lines))


def log_messages(path):
    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages(log_time_order=True)]


def test_a_wall_clock_run_is_watched_live(tmp_path):
    def watched(attempt):
        out = tmp_path / f"run{attempt}"
        out.mkdir()
        proc, url = start_live_run(out, "hal.clock=wall", "plant.model=upright", "controller.Ts=0.01",
                                   "duration=2")
        assert url.startswith("ws://127.0.0.1:")  # loopback unless live.host says otherwise
        with FoxgloveClient(url) as client:
            client.wait_for(["/cartpole/state", "/controller/control", "/scenario/events", "/run/metrics"])
            assert json.loads(client.channels["/cartpole/state"]["schema"])["title"] == "cpsmc.CartPoleState"
            client.subscribe(["/cartpole/state", "/run/metrics"])
            got = client.messages()
        assert proc.wait(timeout=60) == 0
        return out, got, [m for topic, _, m in got if topic == "/run/metrics"]

    # A stall past the simulated driver's watchdog stops the cart (as a real one would): once more.
    out, got, metrics = once_more_after_a_stall(
        watched, good=lambda r: bool(r[2]) and r[2][0]["status"] == "ok",
        loop=lambda r: r[2][0].get("loop") if r[2] else None)
    states = [m for topic, _, m in got if topic == "/cartpole/state"]
    assert len(states) >= 150, f"{len(states)} of the 200 periods' states arrived"
    assert set(states[0]) == {"t", "theta", "dtheta", "y", "dy", "f_ext"}
    # What arrived is what the log holds: the same messages, byte for byte as JSON.
    logged = [json.loads(d) for topic, _, d in log_messages(out / "run.mcap") if topic == "/cartpole/state"]
    assert states == logged[-len(states):]
    assert metrics and metrics[0]["status"] == "ok" and metrics[0]["loop"]["clock"] == "wall"


def test_a_can_run_serves_the_estimate_and_the_frames(tmp_path):
    def served(out):
        out.mkdir()
        proc, url = start_live_run(out, "hal=can", "duration=1")
        with FoxgloveClient(url) as client:
            client.wait_for(["/estimate/state", "/can/frames"])
            client.subscribe(["/estimate/state", "/can/frames"])
            got = client.messages()
            assert not client.status, client.status  # e.g. a subscription the server refused
        return proc.wait(timeout=60), got, json.loads((out / "metrics.json").read_text())

    code, got, metrics = once_more_after_a_stall(lambda attempt: served(tmp_path / f"run{attempt}"),
                                                 good=lambda r: r[2]["status"] == "ok", loop=lambda r: r[2].get("loop"))
    assert code == 0 and metrics["status"] == "ok", metrics
    topics = [t for t, _, _ in got]
    counts = {t: topics.count(t) for t in set(topics)}
    assert counts.get("/estimate/state", 0) >= 50 and counts.get("/can/frames", 0) >= 100, (counts, metrics.get("loop"))
    frame = next(m for t, _, m in got if t == "/can/frames")
    assert {"direction", "id", "name", "signals"} <= set(frame)


def test_a_sim_time_run_is_throttled_and_its_log_unchanged(tmp_path):
    base = ["controller=asta", "scenario=disturbance", "duration=2", "seed=3"]
    (tmp_path / "live").mkdir()
    proc, url = start_live_run(tmp_path / "live", *base, "live.rate_hz=20")
    with FoxgloveClient(url) as client:
        client.wait_for(["/cartpole/state", "/scenario/events"])
        client.subscribe(["/cartpole/state", "/scenario/events"])
        got = client.messages()
        assert not client.status, client.status
    assert proc.wait(timeout=60) == 0
    states = [m for t, _, m in got if t == "/cartpole/state"]
    # At most 20 per simulated second of the 2 s run (+ the run's last row), at least most of them.
    assert 30 <= len(states) <= 2 * 20 + 1
    gaps = [b["t"] - a["t"] for a, b in zip(states, states[1:])]
    assert min(gaps) >= 0.05 - 1e-9
    assert any(m["kind"].startswith("pulse") or m["kind"] == "end" for t, _, m in got if t == "/scenario/events")
    (tmp_path / "plain").mkdir()
    assert cli_in_process(*base, f"hydra.run.dir={tmp_path / 'plain'}", cwd=tmp_path / "plain").returncode == 0
    with_view = log_messages(tmp_path / "live" / "run.mcap")
    without = log_messages(tmp_path / "plain" / "run.mcap")
    drop = {"/run/metrics"}  # the metrics hold the run's wall time and its overrides
    assert [m for m in with_view if m[0] not in drop] == [m for m in without if m[0] not in drop]


def test_bad_live_keys_are_refused_in_one_line(tmp_path):
    for override, message in (("live.port=70000", "live.port: must be a port number"),
                              ("live.rate_hz=0", "live.rate_hz: must be > 0")):
        r = cli_refusal("live=true", override, cwd=tmp_path)
        assert r.returncode == 2 and message in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1


def test_a_port_in_use_is_refused_before_anything_is_written(tmp_path):
    import socket

    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        r = cli_refusal("live=true", f"live.port={port}", "duration=0.2", f"hydra.run.dir={tmp_path / 'one'}",
                        cwd=tmp_path)  # refused before Hydra starts
        assert r.returncode == 2 and f"live.port: cannot serve on 127.0.0.1:{port}" in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "one").exists()  # nothing written
        # A sweep's job runs on without the view and says so.
        r = cli_in_process("-m", "live=true", f"live.port={port}", "duration=0.2", "seed=1,2",
                           f"hydra.sweep.dir={tmp_path / 'sweep'}", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert r.stderr.count("this job runs without a live view") == 2, r.stderr
        assert all(json.loads(p.read_text())["status"] == "ok" for p in (tmp_path / "sweep").glob("*/metrics.json"))


def test_channels_exist_before_the_view_serves():
    from cpsmc.io.live import LiveView

    view = LiveView("127.0.0.1", 0, None)
    view.add_channel(1, "/a", {"title": "a", "type": "object"})
    view.start()
    try:
        with pytest.raises(RuntimeError, match="/b added after the server started"):
            view.add_channel(2, "/b", {"title": "b", "type": "object"})
    finally:
        view.close()


def test_the_headless_viewer_watches_a_run(tmp_path):
    def watched(attempt):
        out = tmp_path / f"run{attempt}"
        out.mkdir()
        proc, url = start_live_run(out, "hal.clock=wall", "plant.model=upright", "controller.Ts=0.01",
                                   "duration=2.5")
        viewer = subprocess.run([sys.executable, "-m", "cpsmc.live", url], capture_output=True, text=True,
                                timeout=120)
        assert proc.wait(timeout=60) == 0
        return viewer, json.loads((out / "metrics.json").read_text())

    # A stall past the simulated driver's watchdog stops the cart (as a real one would): once more.
    viewer, _ = once_more_after_a_stall(watched, good=lambda r: r[1]["status"] == "ok",
                                        loop=lambda r: r[1].get("loop"))
    assert viewer.returncode == 0, viewer.stderr
    assert re.search(r"/cartpole/state \d+/s", viewer.stdout), viewer.stdout
    assert "run ended: ok" in viewer.stdout


def test_a_burst_of_a_logged_second_reaches_the_viewer_whole():
    """A CAN run's frames reach the view in one block per logged second: a
    burst of 10000 messages (published in a few ms: ten seconds of a CAN run's
    frames) must all arrive. The SDK's default backlog (about a thousand per
    viewer) dropped the oldest."""
    from cpsmc.io.live import LiveView

    view = LiveView("127.0.0.1", 0, None)
    view.add_channel(1, "/burst", {"title": "burst", "type": "object", "properties": {"i": {"type": "number"}}})
    view.start()
    got = {"count": 0}
    everything = threading.Event()

    def arrived(topic):
        got["count"] += 1
        if got["count"] == 10000:
            everything.set()

    def viewer():
        with FoxgloveClient(view.url) as client:
            client.wait_for(["/burst"])
            client.subscribe(["/burst"])
            got["messages"] = client.messages(on_message=arrived)

    thread = threading.Thread(target=viewer)
    thread.start()
    assert view.listener.event.wait(30), "the viewer never subscribed"
    time.sleep(0.3)  # the viewer's subscription settles (as LiveView.wait_for_client does)
    for i in range(10000):
        view.publish(1, json.dumps({"i": i, "frame": "x" * 100}).encode(), i * 1000)  # a CAN frame's size
    # Until the last one arrives; what a full backlog dropped never does, and the
    # assertion below then says which are missing.
    everything.wait(30)
    view.close()
    thread.join(timeout=30)
    assert [m["i"] for _, _, m in got["messages"]] == list(range(10000))


def test_a_live_view_beyond_loopback_is_refused_unless_allowed(tmp_path):
    from cpsmc.config.compose import LiveConfig
    from cpsmc.io.live import check, loopback

    for host in ("0.0.0.0", "192.168.1.20", "::", "example.org"):
        proc = cli_refusal("live=true", f"live.host={host}", "duration=0.2", cwd=tmp_path)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert f"live.host: {host} is reachable from other machines" in proc.stderr, proc.stderr
        assert "live.allow_remote=true" in proc.stderr
    assert all(loopback(h) for h in ("127.0.0.1", "127.3.2.1", "::1", "localhost"))
    check(LiveConfig(host="0.0.0.0", port=0, allow_remote=True))  # allowed when asked for
    check(LiveConfig(host="0.0.0.0", port=0, allow_remote=False))  # and nothing to refuse while no view is served
    assert not list(tmp_path.iterdir())  # nothing written by a refusal


def test_an_allowed_remote_live_view_says_it_is_open_to_every_machine(capsys):
    from cpsmc.config.compose import compose
    from cpsmc.config.typed import typed_config
    from cpsmc.io.live import open_live

    config = typed_config(compose(["live=true", "live.host=0.0.0.0", "live.port=0", "live.allow_remote=true"]))
    view = open_live(config)  # not started: nothing listens in this test
    try:
        err = capsys.readouterr().err
        assert "warning: live.host=0.0.0.0: the live view is open to every machine" in err
        assert "without authentication" in err
    finally:
        view.close()
