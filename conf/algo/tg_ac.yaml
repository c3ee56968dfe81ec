# Preset: TG-AC (thesis Algorithm 2): actor-critic with ratio-weighted one-step TD errors.
# The same agent as algo=ac plus adversary=tg (equivalent to `algo=ac adversary=tg`).
defaults:
  - ac
  - override /adversary@_global_.adversary: tg
  - _self_
