# @package _global_
# Fault x severity matrix (ASTA at 100 Hz, the fault from 1 s on; cpsmc/hal/faults.py):
# on the CAN link of a HIL run with the run's own virtual cart, or with
# hal=sim on the simulated cart in simulated time (seconds; the frame-level
# faults, which need a CAN link, are left out there). The sweep directory
# gets faults.md / faults.csv: stayed up, detected (by whom), time from the
# fault to motors off, frames lost, and whether the log is complete.
# Run with: python experiments/run.py -m experiment=faults [hal=sim]
defaults:
  - override /hal: can
  - override /controller: asta
experiment_name: faults
duration: 4.0
plant:            # what hal=can sets anyway (conf/hal_defaults/can.yaml), for hal=sim too
  model: upright
  dt: 1.0e-3
controller:
  Ts: 0.01
hydra:
  sweeper:
    params:
      hal/fault: ${cpsmc.faults_for:${hal.name},"none,drop_1pct,drop_5pct,drop_20pct,latency_2ms,latency_5ms,latency_20ms,duplicate_20pct,reorder_20pct,corrupt_5pct,corrupt_30pct,sensor_silent,sensor_stuck,motor_dead,controller_dead"}
  sweep:
    subdir: ${hydra.job.num}_${hal.fault.kind}_${hal.fault.severity}
