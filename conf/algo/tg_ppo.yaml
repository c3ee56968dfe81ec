# Preset: TG-PPO (thesis Algorithm 3): PPO whose advantages and value targets are GAE under the
# adversary's kernel; the adversary (adversary=tg) is trained by the transition gradient. With
# conf/adversary/tg.yaml's collection: adversarial the env draws its noise from the adversary, so the
# agent's estimate needs no ratios; with collection: nominal (the thesis, +experiment=thesis_mujoco_tg)
# it is estimated from nominal data by cumulative transition ratios.
# The same agent as algo=ppo plus adversary=tg (equivalent to `algo=ppo adversary=tg`).
defaults:
  - ppo
  - override /adversary@_global_.adversary: tg
  - _self_
