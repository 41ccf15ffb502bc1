# Simulated hardware. sensors: ideal (the true state passes through, the
# paper's full-state feedback) | realistic (encoder + IMU + estimator).
defaults:
  - sim_schema
  - /hal/sensor@sensor: default
  - /hal/fault@fault: none     # hal/fault=sensor_silent ... (conf/hal/fault/)
  - _self_
sensors: ideal
clock: sim                  # sim: as fast as the machine goes | wall: the simulated cart in real time
