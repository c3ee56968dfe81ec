defaults:
  - eval_schema
  - _self_

# Deterministic (mean-action) episodes under the training noise, every `interval` frames.
interval: 50000
episodes: 5
max_steps: 1000
