defaults:
  - algo_schema
  - _self_

# REINFORCE baseline: Monte-Carlo returns (lambda=1), no clipping, one pass per batch; the
# critic is used only as a baseline (set critic_coeff to train it).
name: pg
gamma: 0.99
lmbda: 1.0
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
