# An injected fault (cpsmc/hal/faults.py), from start_s; hal=sim or hal=can.
kind: corrupt
severity: 0.3
start_s: 1.0
