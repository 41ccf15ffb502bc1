# A fault on the CAN link of a HIL run (cpsmc/faults.py), from start_s.
kind: drop
severity: 0.05
start_s: 1.0
