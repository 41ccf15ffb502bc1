# @package _global_
# What hal=can changes elsewhere: a real (or virtual) cart is an upright
# pendulum, its loop runs in wall-clock time at 100 Hz, its physics at 1 kHz.
plant:
  model: upright
  dt: 1.0e-3
controller:
  Ts: 0.01
