# The scenario's event and its defaults: cpsmc.core.scenarios.MassChange (the paper does not
# state which masses change, or in which direction; docs/paper.md §5).
defaults:
  - uncertainty_schema
  - _self_
