# An injected fault (cpsmc/hal/faults.py), from start_s; hal=sim or hal=can.
kind: controller_dead
severity: 0
start_s: 1.0
