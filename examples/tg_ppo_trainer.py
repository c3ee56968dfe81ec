"""TG-PPO with torchrl_tg's ``Trainer``, built by hand from TorchRL objects: no Hydra, any MuJoCo env.

``tg_ppo_minimal.py`` writes the loop itself; this program hands the loop to
:class:`torchrl_tg.training.trainer.Trainer`, which adds what a real run needs: the two players'
schedule, per-batch value estimation before shuffling, gradient clipping for the agent only,
learning-rate annealing, non-finite checks, pre-emption signals and hooks for evaluation and logging
(here: a TorchRL ``CSVLogger`` and a print every batch).

    python examples/tg_ppo_trainer.py --env Hopper-v5 --frames 100000
"""

from __future__ import annotations

import argparse
import tempfile

import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, DoubleToFloat, GymEnv, RewardSum, StepCounter, TransformedEnv
from torchrl.record.loggers import CSVLogger

from torchrl_tg.envs import NoisyVelocity
from torchrl_tg.modules import make_transition_adversary
from torchrl_tg.objectives import TGPPOLoss
from torchrl_tg.training.factories import make_actor_critic
from torchrl_tg.training.hooks import EvaluationHook, LoggerHook
from torchrl_tg.training.trainer import PlayerSchedule, Trainer


def make_env(env_id: str, std: float, seed: int) -> TransformedEnv:
    """The nominal kernel: Gaussian noise of ``std`` on the simulator's velocities after each step."""
    env = TransformedEnv(GymEnv(env_id), Compose(NoisyVelocity(std, seed=seed), DoubleToFloat(),
                                                 StepCounter(), RewardSum()))
    env.set_seed(seed)
    return env


def main(env_id: str = "InvertedPendulum-v5", frames: int = 20_000, batch: int = 1024,
         std: float = 0.05, beta: float = 1.0, seed: int = 0, log_dir: str | None = None) -> Trainer:
    torch.manual_seed(seed)
    env = make_env(env_id, std, seed)
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    vel_dim = env.observation_spec["transition_noise"].shape[-1]

    nets = make_actor_critic(env, hidden_sizes=[64, 64])  # CleanRL's PPO MLPs from the env's specs
    actor, critic = nets.actor, nets.critic
    adversary = make_transition_adversary(obs_dim, act_dim, vel_dim, std=std)

    loss = TGPPOLoss(actor, critic, adversary, beta=beta, entropy_coeff=0.0, critic_coeff=0.25,
                     loss_critic_type="l2", normalize_advantage=True)
    loss.make_value_estimator(gamma=0.99, lmbda=0.95)  # RatioWeightedGAE
    optimizers = {
        "agent": torch.optim.Adam(loss.agent_parameters(), lr=3e-4, eps=1e-5),
        "adversary": torch.optim.Adam(loss.adversary_parameters(), lr=3e-4, eps=1e-5),
    }
    collector = Collector(env, actor, frames_per_batch=batch, total_frames=frames,
                          auto_register_policy_transforms=False)
    n_batches = frames // batch
    trainer = Trainer(
        collector, loss, optimizers,
        total_frames=frames, num_epochs=4, minibatch_size=64,
        schedule=PlayerSchedule(update_every=1, steps_per_round=1),  # thesis Algorithm 3
        max_grad_norm=0.5,
        lr_schedule=lambda it: 3e-4 * (1 - (it - 1) / n_batches),
    )
    trainer.register_op("add_metrics", EvaluationHook(
        make_env(env_id, std, seed + 10_000), actor, interval=max(frames // 4, batch), episodes=2,
        max_steps=1000))
    logger = CSVLogger(exp_name="tg_ppo", log_dir=log_dir or tempfile.mkdtemp())
    trainer.register_op("log", LoggerHook(logger))
    trainer.register_op("log", lambda t, m: print(
        f"{t.frames:>8} frames  kl={m.get('adversary/kl', float('nan')):.2e}  "
        f"return={m.get('train/episode_return', float('nan')):.1f}"))
    try:
        trainer.train()
    finally:
        trainer.close()
    print(f"logs: {logger.experiment.log_dir}")  # one CSV per metric under scalars/
    return trainer


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="InvertedPendulum-v5", help="any env torchrl_tg has a simulator for")
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--std", type=float, default=0.05)
    parser.add_argument("--beta", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--log-dir", default=None)
    a = parser.parse_args()
    main(a.env, a.frames, a.batch, a.std, a.beta, a.seed, a.log_dir)
