defaults:
  - sim_schema
  - _self_
sensors: ideal
