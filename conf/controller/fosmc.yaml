defaults:
  - fosmc_schema
  - _self_
