"""The virtual cart as its own program: the motor driver, encoder and IMU nodes
of a cart on a CAN bus, with the physics of either plant, in real time. It
serves one controller session after another (a ``-m`` sweep, or run after
run); each new session returns it to x0 unless the controller says
``hal.session_reset=false``.

    python hil/virtual_cart.py --plant pymunk --interface socketcan --channel vcan0
    python hil/virtual_cart.py --plant ode --interface remote --channel ws://127.0.0.1:54701/

Then, in another shell, the controller:

    python experiments/run.py hal=can hal.virtual_cart=false \\
        hal.can.interface=socketcan hal.can.channel=vcan0 plant=pymunk

Extra ``key=value`` arguments are config overrides for the plant and the
cart (e.g. ``plant.ground_friction=1 hal.sensors=ideal x0=[0.05,0,0,0]``).
It stops after ``--duration`` seconds, or on Ctrl-C / SIGTERM, and prints
what it counted (frames rejected, watchdog trips, emergency stops).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading

import numpy as np

from cpsmc.config.build import ConfigError, build
from cpsmc.config.compose import compose
from cpsmc.config.explain import one_line
from cpsmc.hal.can.backend import make_virtual_cart
from cpsmc.hal.can.cart import open_bus


def positive_seconds(text: str) -> float:
    """--duration: a finite number of seconds > 0 (argparse reports the rest in one line)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds > 0, got {text!r}")
    return value


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--plant", choices=("ode", "pymunk"), default="ode")
    parser.add_argument("--interface", default="virtual", help="python-can interface")
    parser.add_argument("--channel", default="cpsmc", help="python-can channel")
    parser.add_argument("--bitrate", type=int, default=500000)
    parser.add_argument("--duration", type=positive_seconds, default=None,
                        help="seconds (default: until stopped)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("overrides", nargs="*", help="config overrides, key=value")
    args = parser.parse_args(argv)
    try:
        cfg = compose([f"plant={args.plant}", "hal=can", f"seed={args.seed}", *args.overrides])
        exp = build(cfg)
        bus = open_bus(args.interface, args.channel, args.bitrate)
    except Exception as exc:  # config and bus errors: one line
        print(f"error: {one_line(exc) if not isinstance(exc, ConfigError) else exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    cart = make_virtual_cart(exp, bus, np.random.default_rng([args.seed, 1]))
    print(f"virtual cart ({args.plant}) on {args.interface}:{args.channel}, ready", flush=True)
    try:
        cart.run(stop, duration=args.duration)
    finally:
        cart.volts[:] = 0.0
        bus.shutdown()
    print(json.dumps({"rejected_frames": dict(cart.link.protocol.rejected),
                      "accepted_frames": cart.link.protocol.accepted,
                      "events": [e[1] for e in cart.events], "physics_overruns": cart.overruns,
                      "theta_end": float(cart.plant.state[0])}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
