# @package _global_
# Thesis 5.3: TG-PPO (Gaussian velocity noise, std 0.01) on six MuJoCo envs, 3M frames, 15 seeds
# (90 runs); the baselines are thesis_mujoco_dr. As the thesis: a fixed beta, nominal collection.
#   python train.py -m +experiment=thesis_mujoco_tg
defaults:
  - override /algo: tg_ppo
  - override /hydra/launcher: joblib   # local parallelism; hydra/launcher=submitit_slurm for a cluster

env:
  noise:
    distribution: gaussian
    std: 0.01
adversary:                  # the thesis's adversary: a fixed beta (Objective 2), nominal collection with
  kl_target: null           # transition adjustment sampling (Theorem 4); the package's defaults are a
  collection: nominal       # KL budget of 0.1 with adversarial collection and a clipped
  clip_epsilon: null        # adversary surrogate (docs/method.md)
collector:
  total_frames: 3000000

hydra:
  sweeper:
    params:
      env: walker2d,hopper,halfcheetah,ant,reacher,inverted_pendulum
      seed: range(15)
