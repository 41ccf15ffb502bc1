# An injected fault (cpsmc/hal/faults.py), from start_s; hal=sim or hal=can.
kind: corrupt
severity: 0.05
start_s: 1.0
