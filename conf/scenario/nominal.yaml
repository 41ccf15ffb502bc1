defaults:
  - nominal_schema
  - _self_
