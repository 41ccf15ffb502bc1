defaults:
  - disturbance_schema
  - _self_
# "an impulse signal is injected at 3 sec": size, duration and where it
# enters are not stated; default a 5 N force pulse on the cart for 10 ms.
start_s: 3.0
duration_s: 0.01
amplitude_N: 5.0
