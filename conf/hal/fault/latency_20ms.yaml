# A fault on the CAN link of a HIL run (cpsmc/faults.py), from start_s.
kind: latency
severity: 0.02
start_s: 1.0
