# @package _global_
# The paper's Table 1: analytic model as printed, section 3.1 gains,
# continuous controller (Ts = dt = 1e-4 s), 10 s, three scenarios.
# Run with: python experiments/run.py -m experiment=table1
defaults:
  - override /plant: ode
experiment_name: table1
duration: 10.0
plant:
  model: paper
  dt: 1.0e-4
controller:
  Ts: ${plant.dt}
hydra:
  sweeper:
    params:
      controller: fosmc,sta,asta
      scenario: nominal,uncertainty,disturbance
