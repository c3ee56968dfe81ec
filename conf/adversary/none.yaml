defaults:
  - adversary_schema
  - _self_

# No adversary: the agent trains on the nominal kernel (PPO, AC, PG and the DR baselines).
name: none
