# An injected fault (cpsmc/hal/faults.py), from start_s; hal=sim or hal=can.
kind: motor_dead
severity: 0
start_s: 1.0
