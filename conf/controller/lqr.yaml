defaults:
  - lqr_schema
  - _self_
