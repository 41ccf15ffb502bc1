# Simulated hardware. sensors: ideal (the true state passes through, the
# paper's full-state feedback) | realistic (encoder + IMU + estimator).
defaults:
  - sim_schema
  - /hal/sensor@sensor: default
  - _self_
sensors: ideal
