# Preset: TG-PG (thesis Algorithm 1): REINFORCE (lambda=1) against the transition adversary; returns
# of data drawn from the adversary (tg.yaml's collection: adversarial), or cumulative-ratio-weighted
# ones on nominal data (collection: nominal, the thesis, +experiment=thesis_cartpole_pg).
# The same agent as algo=pg plus adversary=tg (equivalent to `algo=pg adversary=tg`).
defaults:
  - pg
  - override /adversary@_global_.adversary: tg
  - _self_
