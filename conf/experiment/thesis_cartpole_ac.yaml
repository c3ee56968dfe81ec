# @package _global_
# Thesis 5.2.2 (Figures 5.3-5.5): CartPole actor-critic with and without the transition gradient,
# training noise 0.001, 0.01 (weak), 0.015 and 0.02 (strong), 15 agents each (120 runs).
#   python train.py -m +experiment=thesis_cartpole_ac
#   torchrl-tg-evaluate multirun/<date>/<time> --out docs/results/cartpole_ac \
#       --noise gaussian --std 0 0.001 0.005 0.01 0.015 0.02 --selection cartpole_rule
# The thesis's Algorithm 2 updates at every step of each episode; the nearest batch update here is
# one pass over a 64-frame batch (a few updates per episode). The package's 2,048 frames per update
# gave AC 245 updates in 500k frames and a last-100 training average of 49 +- 2 (15 seeds, std
# 0.001, measured 2026-12-18); with 64 frames and lr 1e-3, 4 of 4 seeds' training episodes all
# returned 500 by 83k frames (first at 22k-63k; std 0.01). The thesis does not state CartPole's budget: 200k frames per agent here.
defaults:
  - override /env: cartpole
  - override /algo: ac
  - override /hydra/launcher: joblib   # local parallelism; hydra/launcher=submitit_slurm for a cluster

env:
  noise:
    distribution: gaussian
adversary:                  # the thesis's adversary: a fixed beta (Objective 2), nominal collection with
  kl_target: null           # transition adjustment sampling (Theorem 4); the package's defaults are a
  collection: nominal       # KL budget of 0.1 with adversarial collection and a clipped
  clip_epsilon: null        # adversary surrogate (docs/method.md)
collector:
  frames_per_batch: 64
  total_frames: 200000
optim:
  lr: 0.001
keep_checkpoints: true      # the thesis's policy selection (first 100-episode average of 500)
checkpoint_interval: 10240
eval:
  interval: 50000
  max_steps: 500

hydra:
  sweeper:
    params:
      algo: ac,tg_ac
      env.noise.std: 0.001,0.01,0.015,0.02
      seed: range(15)
