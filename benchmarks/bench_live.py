"""Benchmark: does a live viewer cost the wall-clock loop its deadlines? (issue 15)

A hal=can run at 100 Hz for ``--seconds`` (default 60) against the
run's own virtual cart (in its own process), twice in the same session: without a live view,
and with ``live=true`` and a viewer (cpsmc.io.live.FoxgloveClient) subscribed
to every channel. Prints each run's missed deadlines, skipped periods,
p99 jitter and latency, and the messages the viewer received.
Target: 0 missed deadlines with the viewer, as without.

    python benchmarks/bench_live.py [--seconds 60]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from cpsmc.io.live import FoxgloveClient

ROOT = Path(__file__).resolve().parent.parent
RUN = [sys.executable, str(ROOT / "experiments" / "run.py"), "hal=can", "controller.Ts=0.01"]


def run(seconds: float, live: str) -> tuple[dict, int]:
    """live: "off", "server" (live=true, nobody watching) or "viewer" (a client subscribed to everything)."""
    out = Path(tempfile.mkdtemp(prefix="bench-live-"))
    args = [*RUN, f"duration={seconds:g}", f"hydra.run.dir={out}"]
    received = 0
    if live != "viewer":
        extra = ["live=true", "live.port=0"] if live == "server" else []
        subprocess.run(args + extra, cwd=out, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    else:
        proc = subprocess.Popen([*args, "live=true", "live.port=0", "live.wait_for_client_s=30"], cwd=out,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        url = None
        while url is None:
            line = proc.stderr.readline()
            if not line:
                raise SystemExit("the run ended before it served its live view")
            m = re.search(r"live: (ws://\S+)", line)
            url = m.group(1) if m else None
        threading.Thread(target=proc.stderr.read, daemon=True).start()
        with FoxgloveClient(url) as client:
            client.wait_for(["/cartpole/state", "/can/frames", "/estimate/state"])
            client.subscribe(sorted(client.channels))
            received = len(client.messages(timeout=seconds + 60))
        if proc.wait() != 0:
            raise SystemExit("the live run failed")
    return json.loads((out / "metrics.json").read_text())["loop"], received


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--rounds", type=int, default=1, help="rounds of the three variants, alternated")
    args = parser.parse_args()
    print(f"100 Hz x {args.seconds:g} s, hal=can, the run's own virtual cart")
    print(f"{'':>22} {'missed':>7} {'skipped':>8} {'jitter p99 ms':>14} {'latency p99 ms':>15} {'viewer got':>11}")
    labels = {"off": "no live view", "server": "live=true, no viewer", "viewer": "live=true + viewer"}
    totals = {k: 0 for k in labels}
    for _ in range(args.rounds):
        for live, label in labels.items():
            t0 = time.perf_counter()
            loop, got = run(args.seconds, live)
            totals[live] += loop["missed_deadlines"]
            print(f"{label:>22} {loop['missed_deadlines']:>7} {loop['skipped_periods']:>8} "
                  f"{1e3 * loop['jitter_p99_s']:>14.3f} {1e3 * loop['latency_p99_s']:>15.3f} "
                  f"{got if live == 'viewer' else '-':>11}   ({time.perf_counter() - t0:.0f} s)")
    print("missed deadlines in all rounds: " + ", ".join(f"{labels[k]} {v}" for k, v in totals.items()))


if __name__ == "__main__":
    main()
