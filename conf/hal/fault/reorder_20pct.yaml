# An injected fault (cpsmc/hal/faults.py), from start_s; hal=sim or hal=can.
kind: reorder
severity: 0.2
start_s: 1.0
