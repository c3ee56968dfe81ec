"""A simulator torchrl_tg does not know: gymnasium's Pendulum-v1, registered in one line.

NoisyVelocity perturbs the simulator's velocities, so it needs an adapter that reads and writes
them (``torchrl_tg.envs.simulators``). Pendulum's state is ``(theta, theta_dot)`` and its
observation ``(cos theta, sin theta, theta_dot)``: the adapter is four short methods, the
registration one line, and then TG-PPO trains on it as on any built-in env (here with TorchRL's
PPOTrainer through ``make_tg_ppo_trainer``). Register at import time of the module that builds
the env, so that ``ParallelEnv`` workers (started with ``spawn``) see the entry too.

Run ``python examples/custom_simulator.py --frames 4000``.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, DoubleToFloat, GymEnv, TransformedEnv

from torchrl_tg.adapters.torchrl_trainers import make_tg_ppo_trainer
from torchrl_tg.envs import NoisyVelocity, SimulatorAdapter, register_simulator
from torchrl_tg.modules import make_transition_adversary
from torchrl_tg.objectives import TGPPOLoss
from torchrl_tg.training.factories import make_actor_critic


class PendulumAdapter(SimulatorAdapter):
    """Velocity vector = Pendulum's ``state`` (theta, theta_dot); velocity 1 is observation 2."""

    velocity_size = 2

    def __init__(self, env):
        self._env = env.unwrapped

    def get_velocity(self) -> np.ndarray:
        return np.asarray(self._env.state, dtype=np.float64)

    def set_velocity(self, velocity: np.ndarray) -> None:
        self._env.state = np.array(velocity, dtype=np.float64)

    def observe(self) -> np.ndarray:
        return self._env._get_obs()


register_simulator("Pendulum-v1", PendulumAdapter, velocity_indices=(1,), overwrite=True)  # the one line


def main(frames: int = 4000, batch: int = 1000, std: float = 0.05, beta: float = 0.1,
         seed: int = 0) -> dict[str, float]:
    torch.manual_seed(seed)
    env = TransformedEnv(GymEnv("Pendulum-v1"), Compose(NoisyVelocity(std, seed=seed), DoubleToFloat()))
    env.set_seed(seed)
    obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    vel_dim = env.observation_spec["transition_noise"].shape[-1]  # 1: theta_dot only
    nets = make_actor_critic(env, hidden_sizes=[64])
    actor, critic = nets.actor, nets.critic
    loss = TGPPOLoss(actor, critic, make_transition_adversary(obs_dim, act_dim, vel_dim, std=std), beta=beta)
    loss.make_value_estimator(gamma=0.99, lmbda=0.95)
    collector = Collector(env, actor, frames_per_batch=batch, total_frames=frames,
                          auto_register_policy_transforms=False)
    trainer = make_tg_ppo_trainer(collector=collector, loss_module=loss, minibatch_size=64)
    log: dict[str, float] = {}

    def record(optim_steps, average_losses):
        log.update(kl=float(average_losses["kl"]), ratio_mean=float(average_losses["ratio_mean"]))
        print({k: round(v, 4) for k, v in log.items()})

    trainer.register_op("post_optim_complete_log", record)
    trainer.train()
    return log


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=4000)
    parser.add_argument("--batch", type=int, default=1000)
    parser.add_argument("--std", type=float, default=0.05)
    parser.add_argument("--beta", type=float, default=0.1)
    parser.add_argument("--seed", type=int, default=0)
    a = parser.parse_args()
    main(a.frames, a.batch, a.std, a.beta, a.seed)
