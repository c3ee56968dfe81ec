# Preset: TG-PPO (thesis Algorithm 3): PPO whose advantages and value targets are GAE under the
# adversary's kernel, estimated from nominal data by cumulative transition ratios; the adversary
# (adversary=tg) is trained by the transition gradient.
# The same agent as algo=ppo plus adversary=tg (equivalent to `algo=ppo adversary=tg`).
defaults:
  - ppo
  - override /adversary@_global_.adversary: tg
  - _self_
