"""Benchmark: the HIL loop's timing (issue 5), as ``experiments/run.py`` runs
it (MCAP log with every CAN frame included).

1. ASTA at 100 Hz for 60 s against the in-process virtual cart (python-can
   ``virtual`` bus): missed deadlines (target 0), p99 period jitter
   (target <= 0.5 ms), p99 sensor-to-command latency (target <= 1 ms).
2. LQR at 1 kHz for 10 s (target: at most 0.1 % missed deadlines), with the
   cart in its own process on the ``unix_datagram`` bus and the controller
   busy-waiting (``hal.busy_wait=true``), as one would run a cart at 1 kHz.
   The stale-sensor limit is 20 periods (20 ms, the wall-clock time of the
   100 Hz default): the Python virtual cart on a virtual machine stalls for
   2-5 ms a few times in 10 s, and the default 2 ms would end the run there
   (correctly: that is what the limit is for); periods without fresh sensor
   frames are counted and printed instead. Beside it, in the same run:

   * the machine's floor: the same two processes and the same exchange per
     period (Sync out, two frames back, two frames out) over raw Unix datagram
     sockets, with no CAN stack, no physics and no controller. A period this
     loop misses is time the machine did not give (a virtual machine's vCPU
     can stall for milliseconds); no loop on it can miss fewer;
   * the in-process cart (the ``hal=can`` default), which shares Python's GIL
     with the controller.

    python benchmarks/bench_hil.py [--short]     # --short: 10 s and 3 s instead
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(overrides: list[str]) -> dict:
    """One ``experiments/run.py hal=can`` run; its metrics.json loop object."""
    with tempfile.TemporaryDirectory(prefix="cpsmc-bench-hil-") as out:
        proc = subprocess.run([sys.executable, str(ROOT / "experiments" / "run.py"), "hal=can", *overrides,
                               f"hydra.run.dir={out}"], capture_output=True, text=True, timeout=600)
        path = Path(out) / "metrics.json"
        if not path.exists():
            raise RuntimeError(f"the run failed: {proc.stderr.strip()[-500:]}")
        metrics = json.loads(path.read_text())
    if "loop" not in metrics:
        raise RuntimeError(f"the run failed: {metrics.get('error')}")
    return {**metrics["loop"], "status": metrics["status"], "reason": metrics.get("abort_reason")}


def _echo(path: str, seconds: float) -> None:
    """The floor's partner: answer every datagram with two, blocking in recv."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path + ".echo")
    sock.settimeout(seconds)
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            try:
                data, peer = sock.recvfrom(64)
            except socket.timeout:
                break
            if data == b"sync":
                sock.sendto(b"encoder", peer)
                sock.sendto(b"imu", peer)
    finally:
        sock.close()
        os.unlink(path + ".echo")


def _send(sock: socket.socket, data: bytes, path: str) -> None:
    try:
        sock.sendto(data, path)
    except BlockingIOError:
        pass  # the partner's queue (10 datagrams) is full: it stalled; the frame is lost


def machine_floor(seconds: float, Ts: float = 1e-3) -> dict:
    """Missed deadlines of the bare two-process exchange (see the docstring)."""
    directory = tempfile.mkdtemp(prefix="cpsmc-floor-")
    path = os.path.join(directory, "s")
    partner = subprocess.Popen([sys.executable, __file__, "--echo", path, str(seconds + 5)])
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path + ".ctl")
    sock.setblocking(False)
    try:
        deadline = time.monotonic() + 10
        while not os.path.exists(path + ".echo"):
            if time.monotonic() > deadline:
                raise RuntimeError("the floor's partner process did not start")
            time.sleep(0.01)
        n = int(round(seconds / Ts))
        missed = stale = 0
        t0 = time.perf_counter() + 0.05
        for k in range(n):
            t_sched = t0 + k * Ts
            while time.perf_counter() < t_sched:
                pass
            _send(sock, b"sync", path + ".echo")
            got = 0
            while got < 2 and time.perf_counter() < t_sched + 0.8 * Ts:
                try:
                    sock.recv(64)
                    got += 1
                except BlockingIOError:
                    pass
            stale += got < 2
            _send(sock, b"front", path + ".echo")
            _send(sock, b"rear", path + ".echo")
            missed += time.perf_counter() > t_sched + Ts
        return {"cycles": n, "missed_deadlines": missed, "stale_periods": stale}
    finally:
        sock.close()
        partner.terminate()
        partner.wait(timeout=10)
        for name in os.listdir(directory):
            os.unlink(os.path.join(directory, name))
        os.rmdir(directory)


def cross_process_1khz(seconds: float) -> dict:
    channel = f"bench1k-{os.getpid()}"
    cart = subprocess.Popen([sys.executable, str(ROOT / "hil" / "virtual_cart.py"), "--plant", "ode",
                             "--interface", "unix_datagram", "--channel", channel,
                             "--duration", str(seconds + 30)], stdout=subprocess.PIPE, text=True)
    try:
        if "ready" not in cart.stdout.readline():
            raise RuntimeError("the virtual cart did not start")
        return run(["controller=lqr", f"duration={seconds}", "controller.Ts=0.001",
                    "hal.virtual_cart=false", "hal.can.interface=unix_datagram",
                    f"hal.can.channel={channel}", "hal.busy_wait=true",
                    "hal.sensor_timeout_periods=20"])  # see the module docstring
    finally:
        cart.terminate()
        cart.wait(timeout=10)


def share(r: dict) -> float:
    return r["missed_deadlines"] / max(1, r["cycles"])


def describe(r: dict) -> str:
    if not r["cycles"]:
        return f"no period ran ({r['status']}: {r['reason']})"
    ended = "ran to the end" if r["status"] == "ok" else f"{r['status']}: {r['reason']}"
    return (f"{r['missed_deadlines']} missed of {r['cycles']} = {100 * share(r):.3f} %, "
            f"{r['stale_periods']} periods without fresh sensor frames, jitter p99 "
            f"{r['jitter_p99_s'] * 1e3:.3f} ms, latency p99 {r['latency_p99_s'] * 1e3:.3f} ms ({ended})")


def main() -> None:
    if sys.argv[1:2] == ["--echo"]:
        _echo(sys.argv[2], float(sys.argv[3]))
        return
    short = "--short" in sys.argv
    d100, d1k = (10, 3) if short else (60, 10)
    a = run(["controller=asta", f"duration={d100}", f"hal.can.channel=bench100-{os.getpid()}"])
    print(f"100 Hz x {d100} s (ASTA, in-process cart, {a['status']}): {a['missed_deadlines']} missed "
          f"deadlines of {a['cycles']} (target 0), jitter p99 {a['jitter_p99_s'] * 1e3:.3f} ms "
          f"(target <= 0.5), max {a['jitter_max_s'] * 1e3:.2f} ms; latency p99 "
          f"{a['latency_p99_s'] * 1e3:.3f} ms (target <= 1), max {a['latency_max_s'] * 1e3:.2f} ms",
          flush=True)
    floor = machine_floor(d1k)
    print(f"1 kHz x {d1k} s, machine floor (bare exchange between two processes): "
          f"{floor['missed_deadlines']} missed of {floor['cycles']} = {100 * share(floor):.3f} %, "
          f"{floor['stale_periods']} periods without both answers", flush=True)
    b = cross_process_1khz(d1k)
    print(f"1 kHz x {d1k} s (LQR, cart process, unix_datagram, busy-wait): {describe(b)}; "
          f"target <= 0.1 %; {share(b) / max(share(floor), 1 / floor['cycles']):.1f}x the floor",
          flush=True)
    c = run(["controller=lqr", f"duration={d1k}", "controller.Ts=0.001", f"hal.can.channel=bench1k-{os.getpid()}"])
    print(f"1 kHz x {d1k} s (LQR, in-process cart, virtual bus): {describe(c)}", flush=True)


if __name__ == "__main__":
    main()
