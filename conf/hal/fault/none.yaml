# A fault on the CAN link of a HIL run (cpsmc/faults.py), from start_s.
kind: none
severity: 0
start_s: 1.0
