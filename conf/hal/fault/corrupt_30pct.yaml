# A fault on the CAN link of a HIL run (cpsmc/faults.py), from start_s.
kind: corrupt
severity: 0.3
start_s: 1.0
