# @package _global_
# FOSMC behind a first-order actuator lag (hal.lag_s): its chattering is a
# limit cycle, predicted by the relay's describing function and measured in
# the closed loop (cpsmc.studies.describing). Upright analytic model, preset surface,
# section 3.1 gain h; every control period logged. The sweep's report adds
# limit_cycle.csv, limit_cycle.md (prediction beside simulation: frequency,
# sigma's and the command's fundamental amplitudes) and fig_limit_cycle.png.
# Run with: python experiments/run.py -m experiment=limit_cycle
defaults:
  - override /plant: ode
  - override /controller: fosmc
experiment_name: limit_cycle
duration: 4.0
plant:
  model: upright
  dt: 1.0e-4
log:
  max_rate_hz: 10000.0
hydra:
  sweeper:
    params:
      controller.Ts: 1e-4,5e-4
      hal.lag_s: 0.002,0.005,0.01,0.02,0.05
