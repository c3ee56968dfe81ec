# TG-PPO in TorchRL's config system, modelled on TorchRL's
# sota-implementations/ppo_trainer/config/config.yaml (same groups, same layout). What differs:
#   transform0: noisy_velocity          the nominal stochastic kernel p (inside each worker's env)
#   models.adversary_model              sized from the env (dimensions, NoisyVelocity std): nothing typed
#   loss: tg_ppo + loss.value_estimator the loss's own RatioWeightedGAE (no copies of critic/adversary)
#   trainer: tg_ppo                     PPOTrainer + TGValueEstimatorHook + one optimiser per player
#   adversary_optimizer, adversary_clip_norm   the adversary's own lr and clipping
# Run: python examples/torchrl_config/train.py [overrides], e.g. collector.total_frames=4096

defaults:
  - transform@transform0: noisy_velocity
  - transform@transform1: double_to_float
  - transform@transform2: step_counter

  - env@training_env: batched_env
  - env@training_env.create_env_fn: transformed_env
  - env@training_env.create_env_fn.base_env: gym
  - transform@training_env.create_env_fn.transform: compose

  - model@models.policy_model: tanh_normal
  - model@models.value_model: value
  - model@models.adversary_model: transition_adversary

  - network@networks.policy_network: mlp
  - network@networks.value_network: mlp

  - collector@collector: sync

  - replay_buffer@replay_buffer: base
  - storage@replay_buffer.storage: lazy_tensor
  - writer@replay_buffer.writer: round_robin
  - sampler@replay_buffer.sampler: without_replacement
  - trainer@trainer: tg_ppo
  - optimizer@optimizer: adam
  - optimizer@adversary_optimizer: adam
  - loss@loss: tg_ppo
  - value@loss.value_estimator: ratio_weighted_gae
  - _self_

frames_per_batch: 1024
total_frames: 100_000

# Network configurations (InvertedPendulum-v5: 4 observations, 1 action in [-3, 3])
networks:
  policy_network:
    in_features: 4
    out_features: 2     # loc and scale of the 1-d action
    num_cells: [64, 64]
  value_network:
    in_features: 4
    out_features: 1
    num_cells: [64, 64]

# Model configurations
models:
  policy_model:
    return_log_prob: true
    in_keys: ["observation"]
    param_keys: ["loc", "scale"]
    out_keys: ["action"]
    low: -3.0
    high: 3.0
    network: ${networks.policy_network}
  value_model:
    in_keys: ["observation"]
    out_keys: ["state_value"]
    network: ${networks.value_network}
  adversary_model:
    env: ${training_env.create_env_fn}   # one worker's env: sizes and std are read from it
    num_sigma_points: 9
    hidden_sizes: [64, 64]

# Environment configuration: NoisyVelocity first, inside each worker
transform0:
  std: 0.05
  seed: 0          # with num_workers > 1 give the workers distinct seeds
transform2:
  max_steps: 1000

training_env:
  num_workers: 1
  batched_env_type: serial
  create_env_fn:
    base_env:
      env_name: InvertedPendulum-v5
    transform:
      transforms:
        - ${transform0}
        - ${transform1}
        - ${transform2}
    _partial_: true

# Loss configuration (every TGPPOLoss keyword is a field)
loss:
  actor_network: ${models.policy_model}
  critic_network: ${models.value_model}
  adversary_network: ${models.adversary_model}
  beta: 0.1
  entropy_coeff: 0.0
  value_estimator:
    gamma: 0.99
    lmbda: 0.95

# Optimisers: the agent's (actor + critic) and the adversary's
optimizer:
  lr: 3.0e-4
  eps: 1.0e-5
adversary_optimizer:
  lr: 3.0e-4
  eps: 1.0e-5

# Collector configuration: a partial, given the loss's own actor by trainer=tg_ppo
collector:
  create_env_fn: ${training_env}
  frames_per_batch: ${frames_per_batch}
  total_frames: ${total_frames}
  auto_register_policy_transforms: false
  _partial_: true

# Replay buffer configuration: one batch, minibatches without replacement
replay_buffer:
  storage:
    max_size: ${frames_per_batch}
    device: cpu
    ndim: 1
  sampler:
    drop_last: false
    shuffle: true
  writer:
    compilable: false
  batch_size: 64

# Trainer configuration
trainer:
  collector: ${collector}
  optimizer: ${optimizer}
  adversary_optimizer: ${adversary_optimizer}
  replay_buffer: ${replay_buffer}
  loss_module: ${loss}
  logger: null
  total_frames: ${total_frames}
  frame_skip: 1
  clip_norm: 0.5            # the agent's max gradient norm
  adversary_clip_norm: null # the adversary's (null: unclipped)
  progress_bar: false
  seed: 0
  save_trainer_interval: 100_000
  log_interval: 10_000
  save_trainer_file: null
  optim_steps_per_batch: null
  num_epochs: 4
