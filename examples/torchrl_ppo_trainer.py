"""TG-PPO with TorchRL's own ``PPOTrainer``: no Hydra, no train.py, no hand-written loop.

The three torchrl_tg components (``NoisyVelocity``, ``TransitionAdversary``, ``TGPPOLoss``) go into
a TorchRL env, collector and ``torchrl.trainers.algorithms.PPOTrainer`` built by
``torchrl_tg.adapters.torchrl_trainers.make_tg_ppo_trainer``, which registers the two things the trainer lacks:

- ``TGValueEstimatorHook``: the loss's ratio-weighted GAE, once per collected batch, on the batch
  with its time dimension (TorchRL's GAE hook is switched off: ``add_gae=False``);
- ``TwoPlayerOptimizationStepper``: one Adam per player, with its own learning rate and gradient
  clipping (the agent's norm clipped at 0.5, the adversary's unclipped).

Run ``python examples/torchrl_ppo_trainer.py --frames 20000`` (InvertedPendulum-v5 by default).
"""

from __future__ import annotations

import argparse

import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, DoubleToFloat, GymEnv, RewardSum, TransformedEnv

from torchrl_tg.adapters.torchrl_trainers import make_tg_ppo_trainer
from torchrl_tg.envs import NoisyVelocity
from torchrl_tg.modules import make_transition_adversary
from torchrl_tg.objectives import TGPPOLoss
from torchrl_tg.training.factories import make_actor_critic


def main(env_id: str = "InvertedPendulum-v5", frames: int = 20_000, batch: int = 1000,
         std: float = 0.05, beta: float = 0.1, seed: int = 0) -> dict[str, float]:
    torch.manual_seed(seed)
    env = TransformedEnv(
        GymEnv(env_id), Compose(NoisyVelocity(std, seed=seed), DoubleToFloat(), RewardSum())
    )
    env.set_seed(seed)
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    vel_dim = env.observation_spec["transition_noise"].shape[-1]

    # any TorchRL actor (writing "action" and "action_log_prob") and critic ("state_value") will
    # do; these are the package's: CleanRL's PPO MLPs, shaped by the env's specs
    nets = make_actor_critic(env, hidden_sizes=[64, 64])
    actor, critic = nets.actor, nets.critic
    adversary = make_transition_adversary(obs_dim, act_dim, vel_dim, std=std)

    loss = TGPPOLoss(actor, critic, adversary, beta=beta, entropy_coeff=0.0)
    loss.make_value_estimator(gamma=0.99, lmbda=0.95)  # RatioWeightedGAE, run by the trainer's hook

    collector = Collector(env, actor, frames_per_batch=batch, total_frames=frames,
                          auto_register_policy_transforms=False)
    trainer = make_tg_ppo_trainer(
        collector=collector, loss_module=loss, num_epochs=4, minibatch_size=64,
        lr=3e-4, adversary_lr=3e-4, agent_clip_norm=0.5, adversary_clip_norm=None,
    )
    log: dict[str, float] = {}

    def record(batch_losses_step, average_losses):  # TorchRL's post_optim_complete_log stage
        log.update(kl=float(average_losses["kl"]), ratio_mean=float(average_losses["ratio_mean"]),
                   loss_adversary=float(average_losses["loss_adversary"]))
        print({k: round(v, 4) for k, v in log.items()})

    def episode_return(batch):  # the pre_steps_log stage sees every collected batch
        done = batch["next", "done"]
        if done.any():
            log["episode_return"] = float(batch["next", "episode_reward"][done].mean())

    trainer.register_op("post_optim_complete_log", record)
    trainer.register_op("pre_steps_log", episode_return)
    trainer.train()
    return log


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="InvertedPendulum-v5")
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--batch", type=int, default=1000)
    parser.add_argument("--std", type=float, default=0.05)
    parser.add_argument("--beta", type=float, default=0.1)
    parser.add_argument("--seed", type=int, default=0)
    a = parser.parse_args()
    main(a.env, a.frames, a.batch, a.std, a.beta, a.seed)
