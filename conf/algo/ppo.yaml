defaults:
  - algo_schema
  - _self_

# PPO, CleanRL ppo_continuous_action defaults (Huang et al. 2022), the thesis's baseline.
# TorchRL differences, and what we chose: ClipPPOLoss defaults to loss_critic_type=smooth_l1,
# normalize_advantage=False, entropy_coeff=0.01 and no value clipping; CleanRL uses an l2 critic loss
# (0.5 * coef), per-minibatch advantage normalisation, no entropy bonus and value clipping at 0.2.
# We follow CleanRL.
name: ppo
gamma: 0.99
lmbda: 0.95
clip_epsilon: 0.2
clip_value: 0.2          # CleanRL clip_vloss; null disables
num_epochs: 10
num_minibatches: 32
entropy_coeff: 0.0
critic_coeff: 0.25       # CleanRL: vf_coef 0.5 x the 0.5 inside its v_loss; TorchRL's l2 has no 1/2
normalize_advantage: true
loss_critic_type: l2
hidden_sizes: [64, 64]
activation: tanh
normalize_observations: true   # running mean/std, clipped to +-10 (CleanRL NormalizeObservation)
normalize_rewards: true        # divide by running std of the discounted return (NormalizeReward)
fused_update: true             # tensor-level minibatch loss, equal to TorchRL's (tests/test_fused.py), faster (docs/results/throughput.md)
