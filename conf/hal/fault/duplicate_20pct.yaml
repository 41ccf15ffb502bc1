# A fault on the CAN link of a HIL run (cpsmc/faults.py), from start_s.
kind: duplicate
severity: 0.2
start_s: 1.0
