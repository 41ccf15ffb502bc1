# An injected fault (cpsmc/hal/faults.py), from start_s; hal=sim or hal=can.
kind: latency
severity: 0.002
start_s: 1.0
