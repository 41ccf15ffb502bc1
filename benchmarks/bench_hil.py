"""Benchmark: the HIL loop's timing (issue 5), as ``experiments/run.py`` runs
it (MCAP log with every CAN frame included).

1. ASTA at 100 Hz for 60 s, ``--runs`` times (10), against the run's own
   virtual cart in its own process (the ``hal=can`` default; issue 26):
   missed deadlines (target 0 in 10 of 10 runs), p99 period jitter (target
   at most 3x the floor, and <= 0.5 ms), p99 sensor-to-command latency
   (target <= 1 ms). Beside each run, in a process of its own over about the
   same time (from the run's start-up to a few seconds after it), the floor:
   a bare Python loop waking to the same 10 ms deadlines with the loop's
   clock, its p99 lateness and the periods it woke for after their end. Then the
   same run three times with the cart as a thread of the controller's
   process (``hal.virtual_cart_process=false``), for comparison.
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
   * the run's own cart process (the ``hal=can`` default, the loop sleeping),
     and the cart as a thread of the controller's, which shares Python's GIL
     with it.

3. The 1 kHz run ``--runs`` times (10), as issue 13 asks: the distribution of
   missed deadlines, plain and with the real-time options (``hal.realtime``:
   SCHED_FIFO priority 50, the loop pinned to CPU 0 and the cart process to
   CPU 1, memory locked; or SCHED_FIFO with a sleeping loop), beside the
   machine's floor measured before each.
4. Sessions: ``--sessions`` (20) consecutive 10 s runs at 100 Hz against one
   cart process (unix_datagram): every run must end ``ok``.

    python benchmarks/bench_hil.py [--short] [--runs N] [--sessions N] [--only 100hz|1khz|sessions]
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


def sleeping_floor(seconds: float, Ts: float = 0.01) -> dict:
    """A bare Python loop waking every ``Ts`` as the wall-clock loop does
    (:class:`cpsmc.hal.base.Clock`: sleep, then spin the last part), doing
    nothing else: its p99 and max lateness (s) and the periods it woke for
    after their end. A loop that also works can only wake later."""
    import numpy as np

    from cpsmc.hal.base import Clock

    clock = Clock()
    n = int(round(seconds / Ts))
    late = np.empty(n)
    t0 = clock.now() + 0.05
    for k in range(n):
        due = t0 + k * Ts
        late[k] = clock.sleep_until(due) - due
    return {"p99_s": float(np.percentile(late, 99)), "max_s": float(late.max()), "missed": int((late > Ts).sum())}


def distribution_100hz(runs: int, seconds: float) -> None:
    """Issue 26: ASTA at 100 Hz, the cart in its own process, then in a thread.
    The floor runs in a process of its own *during* each run, over the same
    time (a stall of the machine hits both): a missed deadline of the run's
    where the floor also woke a period late is the machine's."""
    for label, extra, n in (("cart in its own process", [], runs),
                            ("cart in the controller's thread", ["hal.virtual_cart_process=false"], min(runs, 3))):
        clean, ratios = 0, []
        for i in range(n):
            floor_proc = subprocess.Popen([sys.executable, __file__, "--floor", str(seconds + 6)],
                                          stdout=subprocess.PIPE, text=True)
            try:
                r = run(["controller=asta", f"duration={seconds}", *extra])
                floor = json.loads(floor_proc.communicate(timeout=seconds + 60)[0])
            finally:
                floor_proc.kill()  # (done by now, unless the run failed)
                floor_proc.wait()
            clean += r["status"] == "ok" and r["missed_deadlines"] == 0
            # (Below a microsecond both are the clock's resolution, not a lateness.)
            ratios.append(max(r["jitter_p99_s"], 1e-6) / max(floor["p99_s"], 1e-6))
            print(f"  100 Hz, {label}: run {i + 1:2d}: {r['status']}, {r['missed_deadlines']} missed of "
                  f"{r['cycles']}, jitter p99 {r['jitter_p99_s'] * 1e3:.3f} ms (max {r['jitter_max_s'] * 1e3:.2f}), "
                  f"latency p99 {r['latency_p99_s'] * 1e3:.3f} ms (max {r['latency_max_s'] * 1e3:.2f}); "
                  f"floor beside it: p99 lateness {floor['p99_s'] * 1e3:.3f} ms (max {floor['max_s'] * 1e3:.2f}, "
                  f"{floor['missed']} periods woken after their end); jitter {ratios[-1]:.2f}x the floor", flush=True)
        print(f"100 Hz x {seconds:g} s x {n} (ASTA, {label}): {clean} of {n} runs ok with 0 missed deadlines "
              f"(target {n} of {n}); jitter p99 at most {max(ratios):.2f}x the floor measured beside it "
              f"(target <= 3x)", flush=True)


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


#: The variants of the 1 kHz run: (label, overrides, CPU of the cart process). SCHED_FIFO is
#: tried with a sleeping loop only: a spinning SCHED_FIFO thread is throttled by the kernel
#: for 50 ms of every second (sched_rt_runtime_us = 950000), 5 % of the periods.
VARIANTS = (
    ("busy-wait", ["hal.busy_wait=true"], None),
    ("busy-wait, cpu 0 (cart cpu 1), memory locked",
     ["hal.busy_wait=true", "hal.realtime.cpu=0", "hal.realtime.lock_memory=true"], 1),
    ("sleeping, SCHED_FIFO 50, memory locked",
     ["hal.busy_wait=false", "hal.realtime.priority=50", "hal.realtime.lock_memory=true"], None),
)


def start_cart(channel: str, seconds: float, cpu=None) -> subprocess.Popen:
    """hil/virtual_cart.py in its own process on ``channel`` (unix_datagram)."""
    cart = subprocess.Popen([sys.executable, str(ROOT / "hil" / "virtual_cart.py"), "--plant", "ode",
                             "--interface", "unix_datagram", "--channel", channel,
                             "--duration", str(seconds)], stdout=subprocess.PIPE, text=True)
    if "ready" not in cart.stdout.readline():
        raise RuntimeError("the virtual cart did not start")
    if cpu is not None:
        os.sched_setaffinity(cart.pid, {cpu})
    return cart


def cross_process_1khz(seconds: float, extra=("hal.busy_wait=true",), cart_cpu=None) -> dict:
    channel = f"bench1k-{os.getpid()}"
    cart = start_cart(channel, seconds + 30, cpu=cart_cpu)
    try:
        return run(["controller=lqr", f"duration={seconds}", "controller.Ts=0.001",
                    "hal.virtual_cart=false", "hal.can.interface=unix_datagram",
                    f"hal.can.channel={channel}",
                    "hal.sensor_timeout_periods=20",  # see the module docstring
                    *extra])
    finally:
        cart.terminate()
        cart.wait(timeout=10)


def distribution_1khz(runs: int, seconds: float) -> None:
    """Issue 13: at most 0.1 % missed deadlines in at least 8 of 10 runs."""
    for label, extra, cart_cpu in VARIANTS:
        shares, floors = [], []
        for _ in range(runs):
            floors.append(share(machine_floor(seconds)))
            r = cross_process_1khz(seconds, extra, cart_cpu)
            shares.append(share(r) if r["cycles"] else 1.0)
            print(f"  {label}: run {len(shares):2d}: {describe(r)}; floor {100 * floors[-1]:.3f} %", flush=True)
        within = sum(v <= 0.001 for v in shares)
        print(f"1 kHz x {seconds:g} s x {runs} ({label}): "
              f"missed % median {100 * sorted(shares)[len(shares) // 2]:.3f}, max {100 * max(shares):.3f}; "
              f"{within} of {runs} runs <= 0.1 % (target >= 8 of 10); machine floor median "
              f"{100 * sorted(floors)[len(floors) // 2]:.3f} %, max {100 * max(floors):.3f} %", flush=True)


def sessions(n: int, seconds: float = 10.0) -> None:
    """Issue 13: ``n`` consecutive runs at 100 Hz against one cart process."""
    channel = f"benchsess-{os.getpid()}"
    cart = start_cart(channel, n * (seconds + 15) + 30)
    results = []
    try:
        for i in range(n):
            r = run(["controller=asta", f"duration={seconds}", "hal.virtual_cart=false",
                     "hal.can.interface=unix_datagram", f"hal.can.channel={channel}"])
            results.append(r)
            print(f"  session {i + 1:2d}: {r['status']}{'' if r['status'] == 'ok' else ': ' + str(r['reason'])}, "
                  f"{r['missed_deadlines']} missed, jitter max {(r['jitter_max_s'] or 0) * 1e3:.2f} ms, "
                  f"stale periods {r['stale_periods']}", flush=True)
    finally:
        cart.terminate()
        out, _ = cart.communicate(timeout=20)
    ok = sum(r["status"] == "ok" for r in results)
    counts = json.loads(out.strip().splitlines()[-1])
    opened = sum(e.endswith("opened") for e in counts["events"])
    print(f"sessions: {ok} of {n} consecutive {seconds:g} s runs at 100 Hz against one cart process ok "
          f"(target {n} of {n}); the cart saw {opened} sessions, rejected frames {counts['rejected_frames']}",
          flush=True)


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
    import argparse

    if sys.argv[1:2] == ["--echo"]:
        _echo(sys.argv[2], float(sys.argv[3]))
        return
    if sys.argv[1:2] == ["--floor"]:
        print(json.dumps(sleeping_floor(float(sys.argv[2]))))
        return
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--short", action="store_true", help="10 s and 3 s runs, 3 of each")
    parser.add_argument("--runs", type=int, default=None, help="100 Hz and 1 kHz runs per configuration (10)")
    parser.add_argument("--sessions", type=int, default=None, help="consecutive 100 Hz sessions (20)")
    parser.add_argument("--only", choices=("100hz", "1khz", "sessions"), default=None)
    args = parser.parse_args()
    short = args.short
    d100, d1k = (10, 3) if short else (60, 10)
    runs = args.runs or (3 if short else 10)
    n_sessions = args.sessions or (3 if short else 20)
    if args.only == "100hz":
        distribution_100hz(runs, d100)
        return
    if args.only == "1khz":
        distribution_1khz(runs, d1k)
        return
    if args.only == "sessions":
        sessions(n_sessions, 3 if short else 10)
        return
    distribution_100hz(runs, d100)
    floor = machine_floor(d1k)
    print(f"1 kHz x {d1k} s, machine floor (bare exchange between two processes): "
          f"{floor['missed_deadlines']} missed of {floor['cycles']} = {100 * share(floor):.3f} %, "
          f"{floor['stale_periods']} periods without both answers", flush=True)
    b = cross_process_1khz(d1k)  # busy-wait, no real-time options
    print(f"1 kHz x {d1k} s (LQR, cart process, unix_datagram, busy-wait): {describe(b)}; "
          f"target <= 0.1 %; {share(b) / max(share(floor), 1 / floor['cycles']):.1f}x the floor",
          flush=True)
    for label, extra in (("the run's own cart process (the default), sleeping", []),
                         ("cart in the controller's thread, virtual bus", ["hal.virtual_cart_process=false"])):
        c = run(["controller=lqr", f"duration={d1k}", "controller.Ts=0.001", *extra])
        print(f"1 kHz x {d1k} s (LQR, {label}): {describe(c)}", flush=True)
    distribution_1khz(runs, d1k)
    sessions(n_sessions, 3 if short else 10)


if __name__ == "__main__":
    main()
