# Preset: TG-PG (thesis Algorithm 1): REINFORCE with cumulative-ratio-weighted returns (lambda=1).
# The same agent as algo=pg plus adversary=tg (equivalent to `algo=pg adversary=tg`).
defaults:
  - pg
  - override /adversary@_global_.adversary: tg
  - _self_
