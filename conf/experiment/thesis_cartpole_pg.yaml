# @package _global_
# Thesis 5.2.1 (Figure 5.2): CartPole policy gradient with and without the transition gradient,
# weak (0.003) and strong (0.01) Gaussian velocity noise, 15 agents each (60 runs).
#   python train.py -m +experiment=thesis_cartpole_pg
#   torchrl-tg-evaluate multirun/<date>/<time> --out docs/results/cartpole_pg \
#       --noise gaussian --std 0 0.001 0.005 0.01 0.015 0.02 --selection cartpole_rule
# The thesis does not state CartPole's frame budget; 500k frames reach 500 with PG on most seeds.
defaults:
  - override /env: cartpole
  - override /algo: pg
  - override /hydra/launcher: joblib   # local parallelism; hydra/launcher=submitit_slurm for a cluster

env:
  noise:
    distribution: gaussian
adversary:                  # the thesis's adversary: a fixed beta (Objective 2), nominal collection with
  kl_target: null           # transition adjustment sampling (Theorem 4); the package's defaults are a
  collection: nominal       # KL budget of 0.1 with adversarial collection and a clipped
  clip_epsilon: null        # adversary surrogate (docs/method.md)
collector:
  total_frames: 500000
keep_checkpoints: true      # the thesis's policy selection (first 100-episode average of 500)
checkpoint_interval: 20480
eval:
  interval: 50000
  max_steps: 500

hydra:
  sweeper:
    params:
      algo: pg,tg_pg
      env.noise.std: 0.003,0.01
      seed: range(15)
