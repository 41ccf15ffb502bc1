# @package _global_
# Sampling and chattering: every law at 9 control periods, log-spaced (the
# 1-2-3-5 series) from
# 1e-4 s to 1e-2 s (whole multiples of the 1e-4 s integration step), on the
# upright analytic model with the preset surfaces and section 3.1 gains.
# Each run logs every control period, so the chattering metrics see u and σ
# at Ts. The sweep's report adds discretization.csv, slopes.csv/.md (the
# log-log slope of sigma_ss against Ts per law, with a 95 % interval) and
# fig_discretization.png (cpsmc.studies.discretization).
# Run with: python experiments/run.py -m experiment=discretization
defaults:
  - override /plant: ode
experiment_name: discretization
duration: 6.0    # a whole number of periods of every Ts
plant:
  model: upright
  dt: 1.0e-4
log:
  max_rate_hz: 10000.0
hydra:
  sweeper:
    params:
      controller: fosmc,sta,asta,fosmc_bl,twisting
      controller.Ts: 1e-4,2e-4,3e-4,5e-4,1e-3,2e-3,3e-3,5e-3,1e-2
