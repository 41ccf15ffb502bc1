# @package _global_
# Monte Carlo robustness on the physical (upright) analytic cart-pole:
# every controller on the same seeded draws of masses, length, initial angle
# and a force pulse. The controllers keep their nominal design.
# Run with: python experiments/run.py experiment=montecarlo montecarlo.n=10000
defaults:
  - override /plant: ode
experiment_name: montecarlo
duration: 10.0
plant:
  model: upright
  dt: 1.0e-3
controller:
  Ts: ${plant.dt}
montecarlo:
  n: 1000
  controllers: [fosmc, sta, asta]
  m_factor: {dist: uniform, a: 0.5, b: 1.5}
  M_factor: {dist: uniform, a: 0.5, b: 1.5}
  l_factor: {dist: uniform, a: 0.8, b: 1.2}
  theta0: {dist: uniform, a: -0.3, b: 0.3}      # rad
  disturbance_N: {dist: normal, a: 0.0, b: 5.0}  # N, for 10 ms at 3 s
  disturbance_start_s: 3.0
  disturbance_duration_s: 0.01
