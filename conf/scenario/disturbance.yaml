# The scenario's event and its defaults: cpsmc.core.scenarios.ForcePulse (the paper does not
# state the impulse's size, duration or where it enters; docs/paper.md §5).
defaults:
  - disturbance_schema
  - _self_
