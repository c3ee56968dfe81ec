"""Train a transition adversary against a *fixed* policy, and evaluate the policy under it.

(Over 600 lines because one attacker, its group of stacked attackers and the strongest-of-attacks protocol share one training loop and its tests.)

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
import statistics
from collections.abc import Callable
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
    #: ``gamma=1, lmbda=1`` attacker sees (on Hopper too short a horizon left the return above the
    #: nominal: ``docs/results/kl_budget/README.md``).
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
            ``make_env_fn()`` env: TorchRL's per-step TensorDict plumbing was most of an attack's
            time (``docs/results/overheads.md``). ``make_env_fn`` still gives the specs.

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


def train_attack_group(
    policies: list[nn.Module],
    env_cfgs: list[Any],
    cfgs: list[AttackConfig],
    *,
    batch_policy: bool = True,
    extra_batches: int = 0,
    on_extra: Callable[[int, nn.Module, int, Any], None] | None = None,
) -> tuple[list[nn.Module], list[list[dict[str, float]]], list[list[Any]]]:
    """Trains G attackers as one group in one process: attacker ``g`` against ``policies[g]`` with
    ``cfgs[g]`` on ``env_cfgs[g]``, each what ``train_adversary(policies[g], make_env_fn, cfgs[g],
    env_cfg=env_cfgs[g])`` trains on its own.

    Each attacker is built as its single attack builds it (seeded with its ``cfg.seed``), with its own
    :class:`~torchrl_tg.collectors.VectorCollector`; the G collectors step together as one
    :class:`~torchrl_tg.collectors.SeedGroupCollector` (each attacker's draws from its own generator
    state, :class:`~torchrl_tg.collectors.SeedRNG`), and after every batch each attacker's update
    runs under its own generator state. With ``batch_policy=False`` every policy and adversary call
    is the single attack's own, so each attacker equals its single attack bit for bit
    (``tests/test_attack.py``); with ``True`` (default) the G policies and the G adversaries run as
    one stacked call per step (the seed groups' :class:`~torchrl_tg.collectors.StackedActor` /
    :class:`~torchrl_tg.collectors.StackedAdversary`), which round in the last float32 bits
    differently, so the batches agree to float32 rounding and drift apart slowly from there.

    The group's attackers must share the collection's shape and noise: ``frames``,
    ``frames_per_batch``, ``num_envs``, ``std`` and the env id; ``collection="adversarial"``.

    Keyword Args:
        batch_policy (bool): stacked policy and adversary calls (see above).
        extra_batches (int): batches collected after training with the trained attackers and
            returned (no update), e.g. for :func:`project_to_radius`.
        on_extra (callable, optional): ``on_extra(g, adversary, k, batch)`` for attacker ``g``'s
            ``k``-th extra batch, called before the next batch is collected (so it may change the
            adversary).

    Returns:
        ``(adversaries, histories, extra)``: per attacker, its adversary, its per-batch history as
        :func:`train_adversary`'s, and its ``extra_batches`` batches.
    """
    from torchrl_tg.collectors.seeds import SeedGroupCollector, SeedRNG
    from torchrl_tg.training.factories import make_env

    if not (len(policies) == len(env_cfgs) == len(cfgs) >= 1):
        raise ValueError(f"train_attack_group: policies, env_cfgs and cfgs must have one equal length >= 1, "
                         f"got {len(policies)}, {len(env_cfgs)}, {len(cfgs)}")
    first = cfgs[0]
    for g, c in enumerate(cfgs):
        _check_attack(c)
        if c.collection != "adversarial":
            raise ValueError(f"train_attack_group: cfgs[{g}].collection must be 'adversarial', got {c.collection!r}")
        for f in ("frames", "frames_per_batch", "num_envs", "std"):
            if getattr(c, f) != getattr(first, f):
                raise ValueError(f"train_attack_group: cfgs[{g}].{f}={getattr(c, f)} differs from cfgs[0]'s "
                                 f"{getattr(first, f)} (a group shares its collection)")
        if env_cfgs[g].id != env_cfgs[0].id:
            raise ValueError(f"train_attack_group: env_cfgs[{g}].id={env_cfgs[g].id!r} differs from "
                             f"{env_cfgs[0].id!r}")
    attackers, members, states = [], [], []
    for policy, env_cfg, cfg in zip(policies, env_cfgs, cfgs):
        def make_env_fn(noise_source=None, env_cfg=env_cfg, seed=cfg.seed):
            return make_env(env_cfg, seed=seed, noise_source=noise_source)

        a = _Attacker(policy, make_env_fn, cfg)
        a.env.close()
        members.append(_vector_collector(policy, a.adversary, cfg, env_cfg))
        attackers.append(a)
        states.append(torch.get_rng_state())
    group = SeedGroupCollector(members, SeedRNG(states), batch_policy=batch_policy)
    histories: list[list[dict[str, float]]] = [[] for _ in attackers]
    extra: list[list[Any]] = [[] for _ in attackers]
    batches = -(-first.frames // first.frames_per_batch)  # a single collector yields whole batches
    try:
        for i in range(batches + extra_batches):
            parts = group.split(group.rollout())
            for g, (a, b) in enumerate(zip(attackers, parts)):
                if i < batches:
                    with group.rng.use(g):
                        histories[g].append(a.update(i, b))
                else:
                    extra[g].append(b)
                    if on_extra is not None:
                        on_extra(g, a.adversary, i - batches, b)
    finally:
        group.shutdown()
    return [a.adversary for a in attackers], histories, extra


def scale_deviation(adversary: nn.Module, scale: float) -> None:
    """Scales the adversary's logits' deviation from the nominal kernel by ``scale``, in place:
    ``logits -> log P_nom + scale (logits - log P_nom)`` for every input, by writing its last linear
    layer (``weight x scale``, ``bias -> log P_nom + scale (bias - log P_nom)``). ``scale = 0`` is the
    nominal kernel, ``1`` leaves it.

    Examples:
        >>> import torch
        >>> from torchrl_tg.modules import make_transition_adversary
        >>> adv = make_transition_adversary(3, 1, velocity_dim=2, std=0.1)
        >>> with torch.no_grad():
        ...     _ = adv.network[-1].bias.add_(torch.randn(18))
        >>> x = torch.randn(4, 4)
        >>> before = adv.logits_from_input(x)
        >>> scale_deviation(adv, 0.5)
        >>> nominal = adv.nominal_logits.expand_as(before)
        >>> bool(torch.allclose(adv.logits_from_input(x), nominal + 0.5 * (before - nominal), atol=1e-6))
        True
    """
    last = [m for m in adversary.network.modules() if isinstance(m, nn.Linear)][-1]
    nominal = adversary.nominal_logits.repeat(adversary.velocity_dim).to(last.bias.dtype)
    with torch.no_grad():
        last.weight.mul_(scale)
        last.bias.copy_(nominal + scale * (last.bias - nominal))


def _mean_kl_at_scales(adversary: nn.Module, inputs) -> Callable[[float], float]:
    """``scale -> mean KL over inputs' rows`` after :func:`scale_deviation` (float64, no write)."""
    with torch.no_grad():
        logits = adversary.logits(inputs).double()
    nominal = adversary.nominal_logits.double().expand_as(logits)
    deviation = logits - nominal
    nominal_lp = adversary.nominal_cell_log_probs(torch.float64)

    def kl(scale: float) -> float:
        lp = adversary.cell_log_probs(nominal + scale * deviation)
        return float(adversary.kl_from_cell_log_probs(lp, nominal_lp).mean())

    return kl


def project_to_radius(adversary: nn.Module, radius: float, inputs, *, max_scale: float = 1e3,
                      rtol: float = 1e-6) -> dict[str, float]:
    """Moves the adversary onto the KL sphere of ``radius`` around the nominal kernel, in place, by
    :func:`scale_deviation` with the scale found by bisection.

    The mean per-step ``KL(p~ || p)`` (summed over velocity dims) over ``inputs``' rows (a
    TensorDict with the adversary's observation and action keys, e.g. the live steps of a batch
    the attacker collected) is matched to ``radius``. Along ``log P_nom + s d`` the KL is convex in
    ``s`` with its minimum 0 at ``s = 0``, so it increases in ``s >= 0`` and bisection finds the
    scale: below 1 for an attacker outside the ball (a projection), above 1 for one inside it
    (brought out to the sphere along its own direction). For a state-independent attacker the KL
    is the same for every row: a closed form of its cell weights. For a state-dependent one it is
    the mean over ``inputs``' states: other states (the projected attacker's own) give another
    mean, so measure it there (:func:`train_attackers` reports both).

    Returns:
        ``{"scale", "kl_before", "kl_after"}``; ``scale = 1`` and nothing written when the
        adversary is at the nominal kernel (no direction) or the radius is out of reach within
        ``max_scale`` (then ``kl_after`` is the KL at ``max_scale``, written).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_tg.modules import make_transition_adversary
        >>> adv = make_transition_adversary(3, 1, velocity_dim=2, std=0.1)
        >>> with torch.no_grad():
        ...     _ = adv.network[-1].bias.add_(torch.randn(18, generator=torch.Generator().manual_seed(0)))
        >>> td = TensorDict(observation=torch.randn(8, 3), action=torch.randn(8, 1), batch_size=[8])
        >>> out = project_to_radius(adv, 0.1, td)
        >>> round(out["kl_before"], 3), round(out["kl_after"], 6), round(out["scale"], 3)
        (0.253, 0.1, 0.505)
    """
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"project_to_radius: radius must be finite and > 0, got {radius}")
    kl = _mean_kl_at_scales(adversary, inputs)
    before = kl(1.0)
    if before <= 0.0:
        return {"scale": 1.0, "kl_before": before, "kl_after": before}
    lo, hi = 0.0, 1.0
    while kl(hi) < radius:
        lo, hi = hi, 2 * hi
        if hi > max_scale:
            scale_deviation(adversary, max_scale)
            return {"scale": max_scale, "kl_before": before, "kl_after": kl(max_scale)}
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        value = kl(mid)
        if abs(value - radius) <= rtol * radius:
            lo = hi = mid
            break
        lo, hi = (mid, hi) if value < radius else (lo, mid)
    scale = 0.5 * (lo + hi)
    scale_deviation(adversary, scale)
    return {"scale": scale, "kl_before": before, "kl_after": _mean_kl_at_scales(adversary, inputs)(1.0)}


#: the attacker families of the strongest-of-attacks protocol: ``si`` one kernel for every state
#: (only its ``D x K`` cell logits trained), ``sd`` the state-dependent network
FAMILIES = {"si": True, "sd": False}


@dataclass
class TrainedAttacker:
    """One trained attacker of :func:`train_attackers` and its KL at each stage.

    Attributes:
        agent: index of the attacked policy.
        family, restart: ``si``/``sd`` (:data:`FAMILIES`) and the restart's index (its own seed).
        radius, std: the KL radius and the std of the nominal Gaussian noise the ball is centred on.
        seed: the attacker's training seed.
        adversary: the trained (and, with projection, projected) adversary.
        history: per-batch diagnostics (:func:`train_adversary`'s).
        kl_dual: mean per-batch KL over the last quarter of training (what the dual ascent holds).
        kl_trained: the trained attacker's mean KL over the live steps of the ``projection_batches``
            fresh batches it collected first.
        scale: :func:`project_to_radius`'s scale of the logits' deviation (1: not projected).
        kl_projected: the KL over the batch of the last projection, after it (= radius to 1e-6).
        kl_check: the final attacker's mean KL over the live steps of ``check_batches`` fresh
            batches that it collected itself (for ``sd`` the states move with the attacker; for
            ``si`` equal to ``kl_projected``).
        beta: the final dual variable.
        projections: how many times it was projected (``sd``: once, then again on its own states
            while they put it off its radius, :func:`train_attackers`' ``reprojections``).
        kl_check_se: the standard error of ``kl_check``: the spread of the check batches' own
            means over ``sqrt(check_batches)`` (NaN for one check batch; 0 to rounding for ``si``).
        check_batches: the batches ``kl_check`` pools.

    A *diverged* attacker (:attr:`diverged`: its training left non-finite parameters, so its kernel
    and KLs are NaN) is no attacker inside the ball: the protocol reports it and leaves it out of
    the worst case (:func:`~torchrl_tg.evaluation.strongest_attack.strongest_attack`).
    """

    agent: int
    family: str
    restart: int
    radius: float
    std: float
    seed: int
    adversary: nn.Module
    history: list[dict[str, float]]
    kl_dual: float
    kl_trained: float
    scale: float
    kl_projected: float
    kl_check: float
    beta: float
    projections: int = 1
    kl_check_se: float = float("nan")
    check_batches: int = 1

    @property
    def diverged(self) -> bool:
        """Whether the attacker's parameters hold a NaN or an infinity."""
        return not all(bool(torch.isfinite(p).all()) for p in self.adversary.parameters())

    def noise_source(self):
        """The attacker's noise draw (for ``run_episodes``/``NoisyVelocity``)."""
        return self.adversary.noise_source()


def _live_inputs(batch):
    flat = batch.reshape(-1)
    return flat[~flat["next", "done"].reshape(-1)].select("observation", "action")


def train_attackers(
    policies: list[nn.Module],
    env_cfgs: list[Any],
    seeds: list[int],
    *,
    radii: list[float],
    std: float,
    base: AttackConfig,
    families: tuple[str, ...] = ("si", "sd"),
    restarts: int = 2,
    project: bool = True,
    batch_policy: bool = True,
    reprojections: int = 0,
    tolerance: float = 0.02,
    projection_batches: int = 1,
    check_batches: int = 1,
) -> list[TrainedAttacker]:
    """Every attacker of the strongest-of-attacks protocol, trained as one group.

    For each agent ``i`` (``policies[i]`` on ``env_cfgs[i]``), radius, family and restart ``r``:
    an attacker with ``base``'s settings, ``kl_target=radius``, ``std``, the family's
    ``state_independent`` and seed ``seeds[i] + 1000 r``. All train together
    (:func:`train_attack_group`). Then each collects ``projection_batches`` batches; with
    ``project`` it is moved onto its radius over their live states (:func:`project_to_radius`), and
    it collects ``check_batches`` last batches on which its KL is measured again
    (:attr:`TrainedAttacker.kl_check`).

    A state-dependent attacker's KL is a mean over states, and projecting it changes the states it
    visits: the KL over its own states can land off the radius (measured: 5 of 24 ``sd`` attackers
    of the committed Hopper agents more than 10% off around std 0.1). With ``reprojections = R``
    each attacker collects ``R`` more batches before the last one, and a state-dependent one whose
    KL over a batch is more than ``tolerance`` (relative) off its radius is projected again over it
    (a fixed-point iteration on its own state distribution). ``R = 0``: one projection, as before.

    Each of these KLs is a mean over one batch's live steps, itself an estimate: around Hopper's
    std 0.1 a 1,000-frame batch holds 4-6 short episodes, and the batch-to-batch spread of a
    state-dependent attacker's KL was 3-13% of the radius (29% for one attacker;
    ``docs/results/evaluation/strongest_attack/kl_se/``), so one batch can neither place the
    attacker on its radius nor show that it is there. ``projection_batches = P`` pools the live
    steps of ``P`` batches for the first projection and for each re-projection round (each round
    collects ``P`` batches); ``check_batches = C`` measures ``kl_check`` over ``C`` pooled batches
    and its standard error from the spread of their own means (:attr:`TrainedAttacker.kl_check_se`).
    A state-independent attacker's KL is the same closed form on every state: exact with ``P = 1``.

    Keyword Args:
        projection_batches (int): batches pooled per projection round (default 1, as before).
        check_batches (int): batches pooled by the check (default 1, as before: no SE).

    Returns:
        the attackers, agent-major, then radius, family, restart.

    Raises:
        ValueError: an unknown family, ``restarts < 1``, ``projection_batches`` or ``check_batches``
            below 1, or lists of different lengths.
    """
    from dataclasses import replace

    unknown = [f for f in families if f not in FAMILIES]
    if unknown or not families:
        raise ValueError(f"train_attackers: families must be a non-empty subset of {list(FAMILIES)}, got "
                         f"{list(families)}")
    if int(restarts) != restarts or restarts < 1:
        raise ValueError(f"train_attackers: restarts must be an integer >= 1, got {restarts!r}")
    if not (len(policies) == len(env_cfgs) == len(seeds)):
        raise ValueError("train_attackers: policies, env_cfgs and seeds must have the same length")
    keys, pols, envs, cfgs = [], [], [], []
    for i, (policy, env_cfg, seed) in enumerate(zip(policies, env_cfgs, seeds)):
        for radius in radii:
            for family in families:
                for r in range(int(restarts)):
                    keys.append((i, float(radius), family, r))
                    pols.append(policy)
                    envs.append(env_cfg)
                    cfgs.append(replace(base, kl_target=float(radius), std=float(std),
                                        state_independent=FAMILIES[family], seed=int(seed) + 1000 * r))
    if int(reprojections) != reprojections or reprojections < 0:
        raise ValueError(f"train_attackers: reprojections must be an integer >= 0, got {reprojections!r}")
    for name, value in (("projection_batches", projection_batches), ("check_batches", check_batches)):
        if int(value) != value or value < 1:
            raise ValueError(f"train_attackers: {name} must be an integer >= 1, got {value!r}")
    P, C = int(projection_batches), int(check_batches)
    rounds = 1 + (int(reprojections) if project else 0)  # rounds of P batches that may project; then the check
    pooled: dict[int, list[Any]] = {}
    kl_trained: dict[int, float] = {}
    check_kls: dict[int, list[float]] = {}
    kl_check: dict[int, float] = {}
    projections: dict[int, dict[str, float]] = {}
    counts: dict[int, int] = {}

    def on_extra(g: int, adversary: nn.Module, k: int, batch) -> None:
        inputs = _live_inputs(batch)
        pooled.setdefault(g, []).append(inputs)
        radius = cfgs[g].kl_target
        if k >= rounds * P:  # a check batch: its own mean (for the SE), then the pooled mean
            check_kls.setdefault(g, []).append(float(_mean_kl_at_scales(adversary, inputs)(1.0)))
            if k == rounds * P + C - 1:
                kl_check[g] = float(_mean_kl_at_scales(adversary, torch.cat(pooled.pop(g)))(1.0))
            return
        if k % P != P - 1:
            return
        inputs = torch.cat(pooled.pop(g))  # the round's P batches' live steps
        kl = float(_mean_kl_at_scales(adversary, inputs)(1.0))
        if k // P == 0:
            kl_trained[g] = kl
            projections[g] = (project_to_radius(adversary, radius, inputs) if project
                              else {"scale": 1.0, "kl_after": kl})
            counts[g] = int(project)
        elif not cfgs[g].state_independent and abs(kl / radius - 1.0) > tolerance:
            again = project_to_radius(adversary, radius, inputs)
            projections[g] = {**again, "scale": projections[g]["scale"] * again["scale"]}
            counts[g] += 1

    adversaries, histories, _ = train_attack_group(pols, envs, cfgs, batch_policy=batch_policy,
                                                   extra_batches=rounds * P + C, on_extra=on_extra)
    out = []
    for g, (i, radius, family, r) in enumerate(keys):
        h = histories[g]
        last = [x["kl"] for x in h[-max(1, len(h) // 4):] if math.isfinite(x["kl"])]
        per = [x for x in check_kls[g] if math.isfinite(x)]  # (a diverged attacker's are NaN)
        se = statistics.stdev(per) / math.sqrt(len(per)) if len(per) > 1 else float("nan")
        out.append(TrainedAttacker(
            agent=i, family=family, restart=r, radius=radius, std=float(std), seed=cfgs[g].seed,
            adversary=adversaries[g], history=h, kl_dual=sum(last) / len(last) if last else float("nan"),
            kl_trained=kl_trained[g], scale=projections[g]["scale"], kl_projected=projections[g]["kl_after"],
            kl_check=kl_check[g], beta=h[-1]["beta"], projections=counts[g], kl_check_se=se,
            check_batches=C))
    return out
