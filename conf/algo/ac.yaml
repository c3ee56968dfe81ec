defaults:
  - algo_schema
  - _self_

# Actor-critic baseline: one-step TD advantage (lambda=0), no clipping, one pass per batch
# (TorchRL's A2C-style update through the same loss code path as ac's TG variant, minus the adversary).
name: ac
gamma: 0.99
lmbda: 0.0
clip_epsilon: null
clip_value: null
num_epochs: 1
num_minibatches: 1
entropy_coeff: 0.0
critic_coeff: 0.25       # CleanRL: vf_coef 0.5 x the 0.5 inside its v_loss; TorchRL's l2 has no 1/2
normalize_advantage: false   # Algorithms 1-2 use the raw (ratio-weighted) advantage
loss_critic_type: l2
hidden_sizes: [64, 64]
activation: tanh
normalize_observations: true
normalize_rewards: true
fused_update: true             # tensor-level minibatch loss, equal to TorchRL's (tests/test_fused.py), faster (docs/results/throughput.md)
