"""TG-PPO in a hand-written TorchRL loop: no Hydra, no train.py.

This is how a user of another TorchRL pipeline lifts the three torchrl_tg components into it:

- ``NoisyVelocity`` makes the simulator's transitions stochastic (nominal kernel p);
- ``TransitionAdversary`` is the perturbed kernel p~_theta over sigma-point cells;
- ``TGPPOLoss`` trains the agent on ratio-weighted GAE and the adversary by the transition gradient.

Everything else is TorchRL: ``GymEnv``, ``Collector``, ``ProbabilisticActor``, ``ValueOperator``,
Adam. Run ``python examples/tg_ppo_minimal.py --frames 20000`` (InvertedPendulum-v5 by default).
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import Compose, DoubleToFloat, GymEnv, RewardSum, TransformedEnv
from torchrl.modules import MLP, ProbabilisticActor, ValueOperator
from torchrl.modules.distributions import IndependentNormal

from torchrl_tg.envs import NoisyVelocity
from torchrl_tg.modules import make_transition_adversary
from torchrl_tg.objectives import TGPPOLoss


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

    actor = ProbabilisticActor(
        TensorDictModule(
            nn.Sequential(MLP(in_features=obs_dim, out_features=act_dim, num_cells=[64, 64],
                              activation_class=nn.Tanh), AddStateIndependentNormalScale(act_dim)),
            ["observation"], ["loc", "scale"],
        ),
        in_keys=["loc", "scale"], spec=env.action_spec, distribution_class=IndependentNormal,
        return_log_prob=True,
    )
    critic = ValueOperator(MLP(in_features=obs_dim, out_features=1, num_cells=[64, 64],
                               activation_class=nn.Tanh), in_keys=["observation"])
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
