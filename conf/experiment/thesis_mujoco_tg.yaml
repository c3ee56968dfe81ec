# @package _global_
# Thesis 5.3: TG-PPO (Gaussian velocity noise, std 0.01) on six MuJoCo envs, 3M frames, 15 seeds
# (90 runs); the baselines are thesis_mujoco_dr. As the thesis, a fixed beta (adversary.kl_target is
# pinned to null; the package's default is a KL budget of 0.01 nats per step, docs/method.md).
#   python train.py -m +experiment=thesis_mujoco_tg
defaults:
  - override /algo: tg_ppo
  - override /hydra/launcher: joblib   # local parallelism; hydra/launcher=submitit_slurm for a cluster

env:
  noise:
    distribution: gaussian
    std: 0.01
adversary:
  kl_target: null           # the thesis's fixed beta (Objective 2); a budget: adversary.kl_target=<nats>
collector:
  total_frames: 3000000

hydra:
  sweeper:
    params:
      env: walker2d,hopper,halfcheetah,ant,reacher,inverted_pendulum
      seed: range(15)
