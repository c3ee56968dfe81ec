env:
  name: cartpole
  id: CartPole-v1
  noise:
    distribution: gaussian
    std: 0.01
    velocity_indices: null
  max_episode_steps: null
algo:
  name: pg
  gamma: 0.99
  lmbda: 1.0
  clip_epsilon: null
  clip_value: null
  num_epochs: 1
  num_minibatches: 1
  entropy_coeff: 0.0
  critic_coeff: 0.25
  normalize_advantage: false
  loss_critic_type: l2
  hidden_sizes:
  - 64
  - 64
  activation: tanh
  normalize_observations: true
  normalize_rewards: true
  fused_update: true
adversary:
  name: none
  num_sigma_points: 9
  std: null
  beta: 1.0
  ratio_mode: exact
  ratio_clip: null
  state_correction: false
  state_ratio_clip: 10.0
  lr: 0.0003
  steps_per_round: 1
  update_every: 1
  collection: nominal
  clip_epsilon: null
  hidden_sizes:
  - 64
  - 64
  kl_target: null
  kl_per_dim: false
  kl_lr: 0.001
  beta_min: 0.001
  beta_max: 1000.0
  ess_warning: 0.05
  estimate_refresh: batch
  alternation: simultaneous
collector:
  backend: vector
  num_envs: 1
  num_workers: 1
  frames_per_batch: 2048
  total_frames: 500000
optim:
  lr: 0.0003
  eps: 1.0e-05
  anneal_lr: true
  max_grad_norm: 0.5
logger:
  backend: csv
  project: torchrl_tg
  mode: offline
  log_interval: 1
  progress_bar: false
  group: null
  job_type: train
eval:
  interval: 500000
  episodes: 5
  max_steps: 500
seed: 0
device: cpu
torch_threads: 1
checkpoint_interval: 20480
resume: null
stop_after_frames: null
run_name: null
num_seeds: 15
keep_checkpoints: true
