# @package _global_
# Fault x severity matrix on the CAN link of a HIL run (ASTA at 100 Hz, in-process
# virtual cart, the fault from 1 s on; cpsmc/faults.py). The sweep directory
# gets faults.md / faults.csv: stayed up, detected (by whom), time from the
# fault to motors off, frames lost, and whether the log is complete.
# Run with: python experiments/run.py -m experiment=faults
defaults:
  - override /hal: can
  - override /controller: asta
experiment_name: faults
duration: 4.0
hydra:
  sweeper:
    params:
      hal/fault: none,drop_1pct,drop_5pct,drop_20pct,latency_2ms,latency_5ms,latency_20ms,duplicate_20pct,reorder_20pct,corrupt_5pct,corrupt_30pct,sensor_silent,sensor_stuck,motor_dead,controller_dead
  sweep:
    subdir: ${hydra.job.num}_${hal.fault.kind}_${hal.fault.severity}
