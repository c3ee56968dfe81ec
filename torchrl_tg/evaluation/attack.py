"""Train a transition adversary against a *fixed* policy, and evaluate the policy under it.

This is the inner loop of the thesis's Algorithms 1-3 with the agent frozen (section 5.1.2 on a
grid world; here on a simulator): the adversary p~_theta descends the policy's return by the
transition gradient while a critic learns the policy's value under p~ (ratio-weighted GAE). The
trained adversary then *attacks* the policy: ``NoisyVelocity(noise_source=adversary.noise_source())``
draws the simulator's velocity noise from p~ instead of p.

Examples:
    >>> from torchrl_tg.evaluation.attack import AttackConfig
    >>> AttackConfig(std=0.1, beta=0.05).num_sigma_points
    9
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import ExplorationType
from torchrl.modules import MLP, ValueOperator

from torchrl_tg._kwargs import strict_kwargs
from torchrl_tg.modules import ObservationNormalizer, make_transition_adversary
from torchrl_tg.objectives import TGPPOLoss
from torchrl_tg.training.episodes import evaluate_policy


@dataclass
class AttackConfig:
    """Hyperparameters of :func:`train_adversary` (defaults: a short attack on a small env)."""

    std: float = 0.1
    beta: float = 0.05
    num_sigma_points: int = 9
    frames: int = 20_000
    frames_per_batch: int = 1_000
    epochs: int = 4
    minibatch: int = 100
    lr: float = 3e-3
    critic_lr: float = 1e-3
    gamma: float = 0.99
    lmbda: float = 0.95
    hidden_sizes: tuple[int, ...] = (64, 64)
    seed: int = 0
    #: KL radius: ``beta`` adapted by dual ascent on ``log beta``
    #: (:class:`~torchrl_tg.objectives.kl_budget.KLBudgetController`) after every adversary step so
    #: that the mean per-step ``KL(p~ || p)`` (summed over velocity dims) tracks it; ``None`` keeps
    #: ``beta`` fixed. ``beta`` is then the initial value.
    kl_target: float | None = None
    kl_lr: float = 0.02
    beta_min: float = 1e-3
    beta_max: float = 1e3
    #: ``"adversarial"``: the attacker collects its own data (the env draws its noise from p~, on
    #: policy for the adversary, no ratio products: the documented choice for budgets of 0.03 nats
    #: per step and more, ``docs/method.md``); ``"nominal"``: data from p corrected by the
    #: transition ratios (Theorem 4), as TG training does by default.
    collection: str = "adversarial"
    #: the adversary's gradient: ``"score"``, the transition gradient's score-function estimator on
    #: ratio-weighted GAE (:meth:`~torchrl_tg.objectives.TGPPOLoss.loss_adversary`, the estimator TG
    #: training uses); ``"cell_sum"``, the one-step term summed over every sigma-point cell with the
    #: critic (:mod:`torchrl_tg.objectives.cell_sum`; ``collection="adversarial"`` only).
    estimator: str = "score"
    #: one kernel for every ``(s, a)``: the network's weights are zero and frozen, only the output
    #: bias (the ``D x K`` cell logits) is trained (a subset of the same KL ball, with far fewer
    #: parameters to estimate).
    state_independent: bool = False
    #: envs stepped together when :func:`train_adversary` gets ``env_cfg`` (the VectorCollector
    #: path); ``frames_per_batch`` must be a multiple of it. One env (default) collects the batches
    #: TorchRL's ``Collector`` does, bit for bit (``tests/test_attack.py``); several cut each env's
    #: trajectory to ``frames_per_batch / num_envs`` steps, which shortens the horizon a
    #: ``gamma=1, lmbda=1`` attacker sees (measured on Hopper: 10 envs x 100 steps left the policy's
    #: return above the nominal, 1 env x 1,000 steps lowered it by 16%).
    num_envs: int = 1


AttackConfig.__init__ = strict_kwargs()(AttackConfig.__init__)  # a misspelt field names itself


def train_adversary(
    policy: nn.Module,
    make_env_fn,
    cfg: AttackConfig,
    *,
    deterministic_policy: bool = True,
    critic: nn.Module | None = None,
    reward_scale: float = 1.0,
    env_cfg: Any = None,
) -> tuple[nn.Module, list[dict[str, float]]]:
    """Trains a :class:`~torchrl_tg.modules.TransitionAdversary` against ``policy`` (frozen).

    With ``cfg.collection="adversarial"`` (default) the data come from the adversary itself
    (``make_env_fn(noise_source=adversary.noise_source())``); with ``"nominal"`` from the nominal
    kernel (``make_env_fn(noise_source=None)``, a ``NoisyVelocity`` env with Gaussian noise of
    ``cfg.std``), corrected by transition ratios (Theorem 4). Each
    batch: ratio-weighted GAE with the current adversary and critic, then ``cfg.epochs`` passes
    of minibatch steps on the adversary's transition-gradient surrogate plus ``beta`` KL and on the
    critic's regression to the ratio-weighted value target. Both are a
    :class:`~torchrl_tg.objectives.TGPPOLoss` (with ``policy`` as its frozen actor):
    :meth:`~torchrl_tg.objectives.TGPPOLoss.loss_adversary` and its ``l2`` critic loss, with its
    own :class:`~torchrl_tg.objectives.RatioWeightedGAE`, so the adversary's objective is the one
    the TG losses train with.

    Args:
        policy: any TorchRL policy module (kept fixed; run deterministically by default).
        make_env_fn: ``make_env_fn(noise_source=None | fn) -> EnvBase`` with NoisyVelocity inside.
        cfg: the attack's hyperparameters.

    Keyword Args:
        deterministic_policy (bool): run ``policy`` at its mean action (what evaluation runs).
        critic (nn.Module, optional): a critic to start from instead of a fresh one, e.g. the
            attacked run's own (a copy is trained; ``critic`` is not changed): a module reading
            ``"observation"`` and writing ``"state_value"``.
        reward_scale (float): rewards are multiplied by it before the value targets (a warm-started
            critic's units: ``1 / sqrt(var + eps)`` of the run's reward scaler).
        env_cfg: the env config ``make_env_fn`` builds from (id, ``max_episode_steps``, noise):
            collect with a :class:`~torchrl_tg.collectors.VectorCollector` over ``cfg.num_envs``
            gymnasium envs (seeds ``cfg.seed + i``) instead of TorchRL's ``Collector`` on one
            ``make_env_fn()`` env: ~2 ms less per frame (TorchRL's per-step TensorDict plumbing),
            which is most of an attack's time. ``make_env_fn`` still gives the specs.

    Returns:
        ``(adversary, history)``: the trained adversary and per-batch diagnostics.
    """
    _check_attack(cfg, reward_scale)
    attacker = _Attacker(policy, make_env_fn, cfg, critic=critic, reward_scale=reward_scale)
    env, adversary = attacker.env, attacker.adversary
    if env_cfg is None:
        if cfg.collection == "adversarial":  # the attacker's own kernel collects (read live, on policy)
            env.close()
            env = make_env_fn(noise_source=adversary.noise_source())
        collector = Collector(
            env, policy, frames_per_batch=cfg.frames_per_batch, total_frames=cfg.frames,
            exploration_type=ExplorationType.DETERMINISTIC if deterministic_policy else ExplorationType.RANDOM,
            auto_register_policy_transforms=False,
        )
    else:
        env.close()  # the specs (and the cell-sum's observation indices) are read
        collector = _vector_collector(policy, adversary, cfg, env_cfg, deterministic_policy)
    history = [attacker.update(i, batch) for i, batch in enumerate(collector)]
    collector.shutdown()
    return adversary, history


def _check_attack(cfg: AttackConfig, reward_scale: float = 1.0) -> None:
    if cfg.collection not in ("nominal", "adversarial"):
        raise ValueError(f"AttackConfig.collection must be 'nominal' or 'adversarial', got {cfg.collection!r}")
    if cfg.estimator not in ("score", "cell_sum"):
        raise ValueError(f"AttackConfig.estimator must be 'score' or 'cell_sum', got {cfg.estimator!r}")
    if cfg.estimator == "cell_sum" and cfg.collection != "adversarial":
        raise ValueError("AttackConfig.estimator='cell_sum' needs collection='adversarial' (its one-step sums "
                         "carry no transition-ratio weights for data from the nominal kernel).")
    if not (math.isfinite(reward_scale) and reward_scale > 0):
        raise ValueError(f"train_adversary: reward_scale must be finite and > 0, got {reward_scale}")


def _vector_collector(policy, adversary, cfg: AttackConfig, env_cfg: Any, deterministic_policy: bool = True):
    from torchrl_tg.training.factories import vector_collector

    if cfg.frames_per_batch % cfg.num_envs:
        raise ValueError(f"AttackConfig: frames_per_batch={cfg.frames_per_batch} must be a multiple of "
                         f"num_envs={cfg.num_envs}")
    return vector_collector(
        env_cfg, policy, num_envs=cfg.num_envs, frames_per_batch=cfg.frames_per_batch,
        total_frames=cfg.frames, seed=cfg.seed,
        noise_source=adversary.noise_source() if cfg.collection == "adversarial" else None,
        exploration_type="deterministic" if deterministic_policy else "random",
    )


class _Attacker:
    """One attacker's models, losses and optimisers (built after ``torch.manual_seed(cfg.seed)``, in
    the order that fixes its initial weights) and its per-batch update (:meth:`update`). A single
    attack (:func:`train_adversary`) and a group (:func:`train_attack_group`) run the same code."""

    def __init__(self, policy: nn.Module, make_env_fn, cfg: AttackConfig, *, critic: nn.Module | None = None,
                 reward_scale: float = 1.0) -> None:
        self.cfg, self.reward_scale = cfg, reward_scale
        torch.manual_seed(cfg.seed)
        self.env = env = make_env_fn(noise_source=None)
        self.obs_dim = obs_dim = env.observation_spec["observation"].shape[-1]
        vel_dim = env.observation_spec["transition_noise"].shape[-1]
        spec = env.action_spec
        discrete = not spec.dtype.is_floating_point
        act_dim = int(spec.space.n) if discrete else spec.shape[-1]
        self.normalizer = normalizer = ObservationNormalizer(obs_dim)
        self.adversary = adversary = make_transition_adversary(
            obs_dim, act_dim, vel_dim, std=cfg.std, num_sigma_points=cfg.num_sigma_points,
            hidden_sizes=cfg.hidden_sizes, normalizer=normalizer,
        )
        if cfg.state_independent:
            layers = [m for m in adversary.network.modules() if isinstance(m, nn.Linear)]
            with torch.no_grad():
                for m in layers:
                    m.weight.zero_()
                    m.weight.requires_grad_(False)
                    if m is not layers[-1]:
                        m.bias.zero_()
                        m.bias.requires_grad_(False)
        if critic is None:
            value_net = MLP(in_features=obs_dim, out_features=1, num_cells=list(cfg.hidden_sizes),
                            activation_class=nn.Tanh)
            critic = ValueOperator(_Normalized(normalizer, value_net), in_keys=["observation"])
        else:
            critic = copy.deepcopy(critic)
            for p in critic.parameters():
                p.requires_grad_(True)
        self.critic = critic
        self.cell_sum = _CellSumObjective(env, critic, cfg.gamma) if cfg.estimator == "cell_sum" else None
        for p in policy.parameters():
            p.requires_grad_(False)
        # only the adversary's and the critic's parts of the loss are used: the policy is fixed
        self.loss = loss = TGPPOLoss(
            policy, critic, adversary, beta=cfg.beta, critic_coeff=1.0, loss_critic_type="l2",
            entropy_bonus=False, normalize_advantage=False, collection=cfg.collection,
        )
        loss.make_value_estimator(gamma=cfg.gamma, lmbda=cfg.lmbda)
        self.controller = None
        if cfg.kl_target is not None:
            from torchrl_tg.objectives.kl_budget import KLBudgetController

            self.controller = KLBudgetController(loss.beta, kl_target=cfg.kl_target, lr=cfg.kl_lr,
                                                 beta_min=cfg.beta_min, beta_max=cfg.beta_max)
        self.adv_opt = torch.optim.Adam([p for p in adversary.parameters() if p.requires_grad], lr=cfg.lr)
        self.critic_opt = torch.optim.Adam(critic.parameters(), lr=cfg.critic_lr)

    def update(self, i: int, batch) -> dict[str, float]:
        """Batch ``i``'s update (its value targets, ``cfg.epochs`` passes of minibatch steps); its
        history row."""
        cfg, loss, adversary = self.cfg, self.loss, self.adversary
        if i == 0:
            self.normalizer.update(batch["observation"].reshape(-1, self.obs_dim))
        batch = batch.exclude("log_transition_ratio")
        if self.reward_scale != 1.0:
            batch.set(("next", "reward"), batch.get(("next", "reward")) * self.reward_scale)
        with torch.no_grad():
            loss.value_estimator(batch)
        flat = batch.reshape(-1)
        for _ in range(cfg.epochs):
            for idx in torch.randperm(flat.numel()).split(cfg.minibatch):
                mb = flat[idx]
                adv_out = (loss.loss_adversary(mb) if self.cell_sum is None
                           else self.cell_sum(adversary, mb, loss.beta))
                loss_adv = adv_out["loss_adversary"]
                loss_critic = loss.loss_critic(mb)[0].mean()
                self.adv_opt.zero_grad()
                self.critic_opt.zero_grad()
                (loss_adv + loss_critic).backward()
                self.adv_opt.step()
                self.critic_opt.step()
                if self.controller is not None:  # the KL at the parameters before this step
                    self.controller(None, adv_out, True)
        with torch.no_grad():
            out = adversary(flat.select("observation", "action", ("next", "transition_noise")).clone())
        done = flat["next", "done"]
        return {
            "frames": (i + 1) * cfg.frames_per_batch,
            "kl": float(out["transition_kl"][~done].mean()),
            "ratio_mean": float(out["log_transition_ratio"][~done].exp().mean()),
            "beta": float(loss.beta),
            "episode_return": float(flat["next", "episode_reward"][done].mean()) if done.any() else float("nan"),
        }

def batch_kl(adversary: nn.Module, batch) -> float:
    """The mean per-step ``KL(p~ || p)`` (summed over velocity dims) over a batch's live steps (a
    done step's noise is not applied), at the adversary's current parameters."""
    flat = batch.reshape(-1)
    with torch.no_grad():
        out = adversary(flat.select("observation", "action").clone())
    return float(out["transition_kl"][~flat["next", "done"]].mean())


class _CellSumObjective:
    """The adversary's loss by the cell-sum estimator (:mod:`torchrl_tg.objectives.cell_sum`):
    ``sum_{d,k} w_theta(k | s, a, d) * gamma * (1 - terminated) * V(s'_{d,k}) + beta * KL`` averaged
    over the minibatch's live steps (done steps carry no noise)."""

    def __init__(self, env, critic: nn.Module, gamma: float) -> None:
        from torchrl_tg.envs import find_noisy_velocity, velocity_observation_indices

        transform = find_noisy_velocity(env)
        if transform is None:
            raise ValueError("train_adversary: estimator='cell_sum' needs an env with a NoisyVelocity transform.")
        self.indices = velocity_observation_indices(transform.adapter, transform.velocity_indices)
        self.clip = getattr(transform.adapter, "observation_clip", None)
        self.critic, self.gamma = critic, gamma

    def __call__(self, adversary, mb, beta: torch.Tensor) -> dict[str, torch.Tensor]:
        from tensordict import TensorDict

        from torchrl_tg.objectives.cell_sum import cell_next_observations, cell_sum_surrogate

        logits = adversary.logits(mb)
        cell_lp = adversary.cell_log_probs(logits)
        dist = adversary.dist_from_logits(logits.detach())
        uniform = torch.rand(logits.shape[:-1], dtype=torch.float64)
        obs = cell_next_observations(mb["next", "observation"], mb["next", "transition_noise"],
                                     dist.cell_noise(uniform), self.indices, self.clip)
        with torch.no_grad():
            value = self.critic(TensorDict({"observation": obs}, batch_size=obs.shape[:-1]))["state_value"]
        live = ~mb["next", "done"].reshape(-1, 1)
        alive = (~mb["next", "terminated"].reshape(-1, 1, 1)).to(value.dtype)
        surrogate = cell_sum_surrogate(cell_lp, self.gamma * alive * value.squeeze(-1))
        kl = adversary.kl_from_cell_log_probs(cell_lp)
        n = live.sum().clamp_min(1)
        kl_mean = (kl * live).sum() / n
        return {"loss_adversary": (surrogate * live).sum() / n + beta * kl_mean, "kl": kl_mean.detach()}


class _Normalized(nn.Module):
    """``net(normalizer.normalize(obs))``: the critic sees the adversary's normalised inputs."""

    def __init__(self, normalizer: ObservationNormalizer, net: nn.Module) -> None:
        super().__init__()
        self.normalizer = normalizer
        self.net = net

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.normalizer.normalize(obs))


def attack_report(
    policy: nn.Module,
    make_env_fn,
    adversary: nn.Module,
    *,
    episodes: int,
    max_steps: int,
) -> dict[str, Any]:
    """Deterministic returns of ``policy`` under the nominal noise and under ``adversary``."""
    nominal = evaluate_policy(make_env_fn(noise_source=None), policy, episodes=episodes, max_steps=max_steps)
    attacked = evaluate_policy(
        make_env_fn(noise_source=adversary.noise_source()), policy, episodes=episodes,
        max_steps=max_steps,
    )
    return {"nominal": nominal, "attacked": attacked}
