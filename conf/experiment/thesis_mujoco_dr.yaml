# @package _global_
# Thesis 5.3 baselines: vanilla PPO (no noise), DR-G PPO (Gaussian, std 0.01) and DR-U PPO (uniform,
# same std) on six MuJoCo envs, 3M frames, 15 seeds (270 runs); TG-PPO is thesis_mujoco_tg.
#   python train.py -m +experiment=thesis_mujoco_dr
#   python train.py -m +experiment=thesis_mujoco_tg
#   torchrl-tg-evaluate multirun/<date> --out docs/results/mujoco --noise gaussian --std 0 0.01 0.1 \
#       --mass 0.5 0.75 1 1.25 1.5 --friction 0.5 0.75 1 1.25 1.5 --attack-kl 0.003 0.01 0.03
defaults:
  - override /algo: ppo
  - override /hydra/launcher: joblib   # local parallelism; hydra/launcher=submitit_slurm for a cluster

env:
  noise:
    std: 0.01
collector:
  total_frames: 3000000

hydra:
  sweeper:
    params:
      env: walker2d,hopper,halfcheetah,ant,reacher,inverted_pendulum
      env.noise.distribution: none,gaussian,uniform
      seed: range(15)
