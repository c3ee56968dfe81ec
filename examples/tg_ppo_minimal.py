"""TG-PPO in a hand-written TorchRL loop: no Hydra, no train.py.

This is how a user of another TorchRL pipeline lifts the three torchrl_tg components into it:

- ``NoisyVelocity`` makes the simulator's transitions stochastic (nominal kernel p);
- ``TransitionAdversary`` is the perturbed kernel p~_theta over sigma-point cells;
- ``TGPPOLoss`` trains the agent on ratio-weighted GAE and the adversary by the transition gradient.

Everything else is TorchRL: ``GymEnv``, ``Collector``, Adam, and a ``ProbabilisticActor`` and
``ValueOperator`` (here the package's CleanRL-style ones, ``make_actor_critic``; any will do).
Run ``python examples/tg_ppo_minimal.py --frames 20000`` (InvertedPendulum-v5 by default).
"""

from __future__ import annotations

import argparse

import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, DoubleToFloat, GymEnv, RewardSum, TransformedEnv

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
    loss.make_value_estimator(gamma=0.99, lmbda=0.95)  # RatioWeightedGAE by default
    agent_opt = torch.optim.Adam(loss.agent_parameters(), lr=3e-4)
    adversary_opt = torch.optim.Adam(loss.adversary_parameters(), lr=3e-4)

    collector = Collector(env, actor, frames_per_batch=batch, total_frames=frames,
                          auto_register_policy_transforms=False)
    log: dict[str, float] = {}
    for data in collector:
        with torch.no_grad():
            loss.value_estimator(data)  # ratios of the *current* adversary, once per batch
        flat = data.reshape(-1)
        for _ in range(4):  # epochs
            for idx in torch.randperm(flat.numel()).split(64):
                out = loss(flat[idx])
                agent_opt.zero_grad()
                adversary_opt.zero_grad()
                agent = out["loss_objective"] + out["loss_critic"]
                (agent + out["loss_adversary"]).backward()  # the players' graphs are disjoint
                agent_opt.step()
                adversary_opt.step()
        done = data["next", "done"]
        if done.any():
            log["episode_return"] = float(data["next", "episode_reward"][done].mean())
        log.update(kl=float(out["kl"]), ratio_mean=float(out["ratio_mean"]))
        print({k: round(v, 4) for k, v in log.items()})
    collector.shutdown()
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
