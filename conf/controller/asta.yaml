defaults:
  - asta_schema
  - _self_
