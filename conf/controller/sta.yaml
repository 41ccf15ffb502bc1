defaults:
  - sta_schema
  - _self_
