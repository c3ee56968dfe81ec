# Preset: TG-AC (thesis Algorithm 2): actor-critic against the transition adversary; one-step TD
# errors on data drawn from the adversary (tg.yaml's collection: adversarial), or ratio-weighted
# ones on nominal data (collection: nominal, the thesis, +experiment=thesis_cartpole_ac).
# The same agent as algo=ac plus adversary=tg (equivalent to `algo=ac adversary=tg`).
defaults:
  - ac
  - override /adversary@_global_.adversary: tg
  - _self_
