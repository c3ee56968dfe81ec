defaults:
  - algo_schema
  - _self_

# TG-PPO (thesis Algorithm 3): PPO whose advantages and value targets are GAE under the
# adversary's kernel, estimated from nominal data by cumulative transition ratios; the adversary
# (adversary/ group) is trained by the transition gradient. Agent hyperparameters as algo=ppo.
name: tg_ppo
gamma: 0.99
lmbda: 0.95
clip_epsilon: 0.2
clip_value: 0.2
num_epochs: 10
num_minibatches: 32
entropy_coeff: 0.0
critic_coeff: 0.25       # CleanRL: vf_coef 0.5 x the 0.5 inside its v_loss; TorchRL's l2 has no 1/2
normalize_advantage: true
loss_critic_type: l2
hidden_sizes: [64, 64]
activation: tanh
normalize_observations: true
normalize_rewards: true
fused_update: true             # tensor-level minibatch loss, equal to TorchRL's (tests/test_fused.py), ~4x faster
