defaults:
  - uncertainty_schema
  - _self_
# "changing its masses with 60% starting from 3 seconds": which masses and
# which direction are not stated; default both masses x1.6 from 3 s.
start_s: 3.0
masses: both    # both | pendulum | cart
factor: 1.6
