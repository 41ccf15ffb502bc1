# @package _global_
# The paper's Table 2: the rigid-body cart (pymunk, four driven wheels on two
# axles, DC motors), section 3.2 gains, control at 100 Hz from IMU and
# encoder feedback through the estimator, 10 s, nominal.
# The paper's surface c = (0.2526, 16.37, 6.45) is not Hurwitz on an upright
# pendulum (docs/paper.md §3): the `preset` rows carry it over with the same
# sliding poles; the `as_printed` rows run it unchanged to show the fall.
# Run with: python experiments/run.py -m experiment=table2
defaults:
  - override /plant: pymunk
  - override /scenario: nominal
  - override /hal: sim
experiment_name: table2
duration: 10.0
hal:
  sensors: realistic   # IMU and encoder feedback, as in the paper (hal.sensors=ideal: full state)
plant:
  dt: 1.0e-3
controller:
  Ts: 0.01
  # Only the as_printed rows need it: the preset surfaces are Hurwitz.
  allow_unstable_surface: true
hydra:
  sweeper:
    params:
      controller: fosmc,sta,asta
      controller.surface: preset,as_printed
