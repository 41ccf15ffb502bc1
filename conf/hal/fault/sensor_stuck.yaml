# An injected fault (cpsmc/hal/faults.py), from start_s; hal=sim or hal=can.
kind: sensor_stuck
severity: 0
start_s: 1.0
