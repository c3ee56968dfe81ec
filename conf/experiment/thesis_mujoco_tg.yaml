# @package _global_
# Thesis 5.3: TG-PPO (Gaussian velocity noise, std 0.01) on six MuJoCo envs, 3M frames, 15 seeds
# (90 runs); the baselines are thesis_mujoco_dr. The KL budget (adversary.kl_target) is left at the
# thesis's fixed beta; add adversary.kl_target=<value> for a calibrated budget (docs/method.md).
#   python train.py -m +experiment=thesis_mujoco_tg
defaults:
  - override /algo: tg_ppo
  - override /hydra/launcher: joblib   # local parallelism; hydra/launcher=submitit_slurm for a cluster

env:
  noise:
    distribution: gaussian
    std: 0.01
collector:
  total_frames: 3000000

hydra:
  sweeper:
    params:
      env: walker2d,hopper,halfcheetah,ant,reacher,inverted_pendulum
      seed: range(15)
