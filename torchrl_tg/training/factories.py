"""Factories for the training graph, composed in this order by ``train.py``.

(Over 600 lines because each node of the training graph has one factory here and the config's validation of it: they are read together with the config.)

``make_env`` -> ``make_models`` -> ``make_collector`` -> ``make_loss`` -> ``make_optimizers`` ->
``make_logger``. Each takes the matching config node (see :mod:`torchrl_tg.training.config`), so a
user who keeps their own loop can call any one of them alone.
"""

from __future__ import annotations

import copy
import functools
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch
from tensordict.nn import (
    AddStateIndependentNormalScale,
    NormalParamExtractor,  # noqa: F401  (re-exported for users building their own heads)
    TensorDictModule,
    TensorDictModuleBase,
    TensorDictSequential,
)
from torch import nn
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import (
    ClipTransform,
    Compose,
    DoubleToFloat,
    EnvBase,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.libs.gym import GymEnv
from torchrl.modules import MLP, ProbabilisticActor, ValueOperator
from torchrl.modules.distributions import IndependentNormal
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from torchrl_tg.envs import NoisyVelocity
from torchrl_tg.modules import ObservationNormalizer, RewardScaler, make_transition_adversary
from torchrl_tg.objectives.fused import FusedPPOObjective
from torchrl_tg.run_folder import RunFolder

_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


# ----------------------------------------------------------------------------------------- env
def check_env_id(env_id: Any, *, field: str = "env.id") -> str:
    """Returns ``env_id`` if it names a registered gymnasium env without a module to import.

    gymnasium reads ``"module:Env-v0"`` as "import ``module``, then make ``Env-v0``", so an id
    taken from a checkpoint or a command line would run an import of its choosing; ``train.py``'s
    config check refuses such ids and so does every factory here (the evaluation CLI builds its envs
    from a checkpoint's config through them).

    Raises:
        ValueError: naming ``field``, for an id with a ``module:`` part or one gymnasium does not know.

    Examples:
        >>> check_env_id("CartPole-v1")
        'CartPole-v1'
        >>> check_env_id("this:Foo-v0")
        Traceback (most recent call last):
        ...
        ValueError: env.id='this:Foo-v0' names a module to import ('this'); give a registered gymnasium id (register your env in your own code before building it).
    """
    import gymnasium

    env_id = str(env_id)
    if ":" in env_id:
        module = env_id.split(":", 1)[0]
        raise ValueError(
            f"{field}={env_id!r} names a module to import ({module!r}); give a registered gymnasium id "
            "(register your env in your own code before building it)."
        )
    if env_id not in gymnasium.envs.registry:
        raise ValueError(f"{field}={env_id!r} is not a registered gymnasium env id.")
    return env_id


def kl_ball_kwargs(noise_cfg: Any) -> dict[str, Any]:
    """``kl_radius`` and ``num_sigma_points`` of an ``env.noise`` node for ``distribution=kl_ball``;
    ``{}`` otherwise (a run stored before these fields existed builds as it did)."""
    if noise_cfg.distribution != "kl_ball":
        return {}
    return {"kl_radius": float(noise_cfg.kl_radius), "num_sigma_points": int(noise_cfg.num_sigma_points)}


def make_single_env(
    env_cfg: Any,
    *,
    seed: int | None = None,
    noise_source: Callable | None = None,
    from_pixels: bool = False,
    render_size: int | None = None,
) -> TransformedEnv:
    """One TorchRL env: ``GymEnv`` + ``NoisyVelocity`` + dtype cast, action clip and episode stats.

    Args:
        env_cfg: an ``env`` config node (``id``, ``noise``, ``max_episode_steps``).

    Keyword Args:
        seed: seeds the simulator (``set_seed``) and NoisyVelocity's own generator.
        noise_source: optional callable replacing the nominal noise draw (see ``NoisyVelocity``).
        from_pixels: also render each step to ``"pixels"`` (``rgb_array``; for videos, see
            :mod:`torchrl_tg.evaluation.record`); the observation is unchanged.
        render_size: with ``from_pixels``, the frames' width and height (MuJoCo envs); ``None``: the
            env's default.
    """
    kwargs: dict[str, Any] = {}
    if env_cfg.max_episode_steps is not None:
        kwargs["max_episode_steps"] = int(env_cfg.max_episode_steps)
    if from_pixels:
        kwargs.update(from_pixels=True, pixels_only=False)
        if render_size is not None:  # a MuJoCo env's frame size (gym.make's width/height)
            kwargs.update(width=int(render_size), height=int(render_size))
    base = GymEnv(check_env_id(env_cfg.id), categorical_action_encoding=True, device="cpu", **kwargs)
    noise = env_cfg.noise
    indices = list(noise.velocity_indices) if noise.velocity_indices is not None else None
    transforms = [
        NoisyVelocity(
            noise.std,
            distribution=noise.distribution,
            velocity_indices=indices,
            seed=seed,
            noise_source=noise_source,
            **kl_ball_kwargs(noise),
        ),
        DoubleToFloat(),
    ]
    action_spec = base.action_spec
    if action_spec.dtype.is_floating_point:
        # CleanRL's ClipAction: the policy's (unclipped) sample is stored and scored; the simulator
        # gets the clipped action.
        low, high = action_spec.space.low, action_spec.space.high
        if torch.all(low == low.flatten()[0]) and torch.all(high == high.flatten()[0]):
            transforms.append(
                ClipTransform(in_keys_inv=["action"], low=float(low.flatten()[0]),
                              high=float(high.flatten()[0]))
            )
    transforms += [StepCounter(), RewardSum()]
    env = TransformedEnv(base, Compose(*transforms))
    if seed is not None:
        env.set_seed(seed)
    return env


def make_env(
    env_cfg: Any,
    *,
    num_envs: int = 1,
    seed: int | None = None,
    noise_source: Callable | None = None,
) -> EnvBase:
    """``num_envs`` copies of :func:`make_single_env` (a ``SerialEnv`` when more than one).

    Env ``i`` is seeded with ``seed + i``.
    """
    if num_envs == 1:
        return make_single_env(env_cfg, seed=seed, noise_source=noise_source)
    fns = [
        functools.partial(
            make_single_env, env_cfg, seed=None if seed is None else seed + i,
            noise_source=noise_source,
        )
        for i in range(num_envs)
    ]
    env = SerialEnv(num_envs, fns)
    if seed is not None:
        env.set_seed(seed)
    return env


# -------------------------------------------------------------------------------------- models
@dataclass
class Models:
    """The networks of one run; ``adversary`` is ``None`` for the baselines.

    ``policy_head`` (normalised observation -> ``(loc, scale)`` or ``logits``) and ``value_head``
    (normalised observation -> value) are the plain ``nn.Module`` cores of ``actor`` and ``critic``
    (same parameters), for tensor-level code such as the fused update.
    """

    actor: ProbabilisticActor
    critic: TensorDictSequential
    policy_head: nn.Module
    value_head: nn.Module
    normalizer: ObservationNormalizer
    reward_scaler: RewardScaler | None
    adversary: Any | None
    discrete: bool

    def state_dict(self) -> dict[str, Any]:
        out = {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "normalizer": self.normalizer.state_dict(),
        }
        if self.reward_scaler is not None:
            out["reward_scaler"] = self.reward_scaler.state_dict()
        if self.adversary is not None:
            out["adversary"] = self.adversary.state_dict()
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Loads every network; a policy-only state (``actor`` and ``normalizer`` alone, from
        :func:`~torchrl_tg.training.checkpoint.policy_checkpoint`) loads the policy and leaves the
        critic, reward scaler and adversary as built (evaluation does not read them)."""
        if set(state) == {"actor", "normalizer"}:
            self.actor.load_state_dict(state["actor"])
            self.normalizer.load_state_dict(state["normalizer"])
            return
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.normalizer.load_state_dict(state["normalizer"])
        if self.reward_scaler is not None:
            self.reward_scaler.load_state_dict(state["reward_scaler"])
        if self.adversary is not None:
            self.adversary.load_state_dict(state["adversary"])


def _mlp(in_dim: int, out_dim: int, hidden: list[int], activation: str, head_std: float) -> MLP:
    """CleanRL's ``layer_init``: orthogonal weights (gain sqrt 2, head ``head_std``), zero bias."""
    net = MLP(
        in_features=in_dim,
        out_features=out_dim,
        num_cells=list(hidden),
        activation_class=_ACTIVATIONS[activation],
    )
    linears = [m for m in net.modules() if isinstance(m, nn.Linear)]
    for i, layer in enumerate(linears):
        nn.init.orthogonal_(layer.weight, head_std if i == len(linears) - 1 else 2**0.5)
        nn.init.zeros_(layer.bias)
    return net


class ActorCritic(NamedTuple):
    """What :func:`make_actor_critic` returns: the agent's two networks and their plain cores."""

    actor: ProbabilisticActor
    critic: TensorDictModuleBase
    policy_head: nn.Module
    value_head: nn.Module
    discrete: bool


def make_actor_critic(
    proof_env: EnvBase,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    *,
    normalizer: ObservationNormalizer | None = None,
    device: torch.device | str = "cpu",
) -> ActorCritic:
    """The agent's actor and critic (CleanRL's PPO networks), shaped by ``proof_env``'s specs.

    A categorical policy over ``logits`` for discrete actions, else a Gaussian over ``loc`` and a
    state-independent ``scale``; a value network writing ``state_value``. Both are MLPs with
    ``hidden_sizes`` and ``activation`` (``"tanh"``, ``"relu"``, ``"elu"``), orthogonally
    initialised (gain sqrt 2, policy head 0.01, value head 1, zero biases). Without ``normalizer``
    they read ``"observation"``; with one (an :class:`~torchrl_tg.modules.ObservationNormalizer`),
    both run it first and read ``"observation_normalized"``. This is what :func:`make_models` builds
    from the config; programs without a config call it directly (``examples/``).

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> from torchrl_tg.training.factories import make_actor_critic
        >>> nets = make_actor_critic(GymEnv("CartPole-v1"), hidden_sizes=[16])
        >>> nets.discrete, "action" in nets.actor.out_keys, nets.critic.out_keys
        (True, True, ['state_value'])
    """
    obs_dim = proof_env.observation_spec["observation"].shape[-1]
    action_spec = proof_env.action_spec
    discrete = not action_spec.dtype.is_floating_point
    hidden = list(hidden_sizes)
    obs_key = "observation" if normalizer is None else "observation_normalized"

    def reading(module: TensorDictModuleBase) -> TensorDictModuleBase:
        return module if normalizer is None else TensorDictSequential(normalizer, module)

    if discrete:
        n_actions = int(action_spec.space.n)
        policy_head = _mlp(obs_dim, n_actions, hidden, activation, 0.01)
        head = TensorDictModule(policy_head, [obs_key], ["logits"])
        actor = ProbabilisticActor(
            reading(head),
            in_keys=["logits"],
            spec=action_spec,
            distribution_class=torch.distributions.Categorical,
            return_log_prob=True,
        )
    else:
        action_dim = action_spec.shape[-1]
        policy_head = nn.Sequential(
            _mlp(obs_dim, action_dim, hidden, activation, 0.01),
            AddStateIndependentNormalScale(action_dim, scale_lb=1e-8),
        )
        head = TensorDictModule(policy_head, [obs_key], ["loc", "scale"])
        actor = ProbabilisticActor(
            reading(head),
            in_keys=["loc", "scale"],
            spec=action_spec,
            distribution_class=IndependentNormal,
            return_log_prob=True,
        )
    value_head = _mlp(obs_dim, 1, hidden, activation, 1.0)
    critic = reading(ValueOperator(value_head, in_keys=[obs_key]))
    return ActorCritic(actor.to(device), critic.to(device), policy_head, value_head, discrete)


def make_models(
    algo_cfg: Any,
    adversary_cfg: Any,
    env_cfg: Any,
    proof_env: EnvBase,
    *,
    env_batch_shape: tuple[int, ...] = (),
    device: torch.device | str = "cpu",
) -> Models:
    """Actor, critic, observation normaliser, reward scaler and (``adversary=tg``) the adversary.

    Shapes come from ``proof_env``'s specs. Observation normalisation lives in the networks, not
    in the env: one running mean/std (updated once per batch) shared by actor, critic and adversary,
    so the env stays a cheap ``GymEnv`` chain and the statistics are checkpointed with the weights.
    ``env_batch_shape`` is the collector's batch shape without time (the reward scaler carries one
    discounted return per environment).
    """
    obs_dim = proof_env.observation_spec["observation"].shape[-1]
    action_spec = proof_env.action_spec
    # Disabled normalisation = a normaliser that is never updated and never clips (identity).
    normalizer = ObservationNormalizer(
        obs_dim, clip=10.0 if algo_cfg.normalize_observations else math.inf
    ).to(device)
    nets = make_actor_critic(proof_env, algo_cfg.hidden_sizes, algo_cfg.activation,
                             normalizer=normalizer, device=device)
    action_dim = int(action_spec.space.n) if nets.discrete else action_spec.shape[-1]
    reward_scaler = (
        RewardScaler(env_batch_shape, gamma=algo_cfg.gamma).to(device)
        if algo_cfg.normalize_rewards
        else None
    )
    adversary = None
    if adversary_cfg.name == "tg":
        velocity_dim = int(proof_env.observation_spec[("transition_noise")].shape[-1])
        adversary = make_transition_adversary(
            obs_dim,
            action_dim,
            velocity_dim,
            std=env_cfg.noise.std,
            num_sigma_points=adversary_cfg.num_sigma_points,
            hidden_sizes=tuple(adversary_cfg.hidden_sizes),
            ratio_mode=adversary_cfg.ratio_mode,
            normalizer=normalizer,
            device=device,
        )
    return Models(nets.actor, nets.critic, nets.policy_head, nets.value_head, normalizer, reward_scaler,
                  adversary, nets.discrete)


# ----------------------------------------------------------------------------------- collector
def vector_collector(env_cfg: Any, policy: nn.Module, *, num_envs: int, **kwargs: Any) -> Any:
    """A :class:`~torchrl_tg.collectors.VectorCollector` over ``num_envs`` gymnasium envs of
    ``env_cfg`` (its id and ``max_episode_steps``) with its velocity noise; ``kwargs`` go to the
    collector (``frames_per_batch``, ``seed``, ``noise_source``, ...). Training's collector and the
    evaluation's episodes are both built here."""
    import gymnasium as gym

    from torchrl_tg.collectors import VectorCollector

    make_kwargs = {}
    if env_cfg.max_episode_steps is not None:
        make_kwargs["max_episode_steps"] = int(env_cfg.max_episode_steps)
    noise = env_cfg.noise
    return VectorCollector(
        [functools.partial(gym.make, check_env_id(env_cfg.id), **make_kwargs)] * num_envs,
        policy,
        noise_std=noise.std,
        noise_distribution=noise.distribution,
        velocity_indices=list(noise.velocity_indices) if noise.velocity_indices is not None else None,
        **kl_ball_kwargs(noise),
        **kwargs,
    )


def make_collector(
    collector_cfg: Any,
    env_cfg: Any,
    policy: nn.Module,
    *,
    seed: int,
    total_frames: int,
    device: torch.device | str = "cpu",
    noise_source: Callable | None = None,
) -> Any:
    """TorchRL ``Collector`` (``backend=single``), ``MultiSyncCollector`` (``backend=multisync``)
    or torchrl_tg's :class:`~torchrl_tg.collectors.VectorCollector` (``backend=vector``).

    Collection runs on CPU; the policy runs on ``device``, except for ``vector``, which steps a
    CPU copy of the policy whose weights ``update_policy_weights_()`` refreshes from ``policy``
    (batches are then moved to ``device`` by the trainer). ``vector`` yields the same keys, values
    and random draws as ``single`` for a fixed seed, faster (``docs/results/throughput.md``).
    """
    if collector_cfg.backend == "vector":
        weights_from = None
        if torch.device(device).type != "cpu":
            weights_from, policy = policy, copy.deepcopy(policy).to("cpu")
        if collector_cfg.num_workers != 1:
            raise ValueError("collector.backend=vector is single-process: set collector.num_workers=1")
        return vector_collector(
            env_cfg, policy, num_envs=collector_cfg.num_envs, frames_per_batch=collector_cfg.frames_per_batch,
            total_frames=total_frames, seed=seed, noise_source=noise_source, weights_from=weights_from,
        )
    common = dict(
        frames_per_batch=collector_cfg.frames_per_batch,
        total_frames=total_frames,
        env_device="cpu",
        storing_device=device,
        policy_device=device,
        auto_register_policy_transforms=False,
    )
    if collector_cfg.backend == "single":
        env = make_env(env_cfg, num_envs=collector_cfg.num_envs, seed=seed, noise_source=noise_source)
        return Collector(env, policy, **common)
    fns = [
        functools.partial(make_env, env_cfg, num_envs=collector_cfg.num_envs, seed=seed + 1000 * w)
        for w in range(collector_cfg.num_workers)
    ]
    return MultiSyncCollector(fns, policy, **common)


# ---------------------------------------------------------------------------------------- loss
def make_loss(algo_cfg: Any, adversary_cfg: Any, models: Models) -> nn.Module:
    """The loss module with its value estimator.

    ``algo=ppo`` without an adversary is TorchRL's ``ClipPPOLoss`` with TorchRL's ``GAE``. Every
    other combination is a configuration of :class:`~torchrl_tg.objectives.TGPPOLoss` with
    :class:`~torchrl_tg.objectives.RatioWeightedGAE`: ``ppo`` + ``adversary=tg`` (TG-PPO: clipped,
    lambda 0.95), ``ac`` (:class:`~torchrl_tg.objectives.TGACLoss`, lambda 0) and ``pg``
    (:class:`~torchrl_tg.objectives.TGPGLoss`, Monte-Carlo returns), with or without the adversary
    (without it all ratios are 1), so the AC and PG baselines share their TG variants' code path.
    """
    from torchrl_tg.objectives import TGACLoss, TGPGLoss, TGPPOLoss

    common = dict(
        entropy_bonus=algo_cfg.entropy_coeff > 0,
        entropy_coeff=algo_cfg.entropy_coeff,
        critic_coeff=algo_cfg.critic_coeff,
        loss_critic_type=algo_cfg.loss_critic_type,
        normalize_advantage=algo_cfg.normalize_advantage,
    )
    tg = models.adversary is not None
    if algo_cfg.name == "ppo" and not tg:
        loss = ClipPPOLoss(
            models.actor, models.critic, clip_epsilon=algo_cfg.clip_epsilon,
            clip_value=algo_cfg.clip_value, **common,
        )
        loss.make_value_estimator(ValueEstimators.GAE, gamma=algo_cfg.gamma, lmbda=algo_cfg.lmbda)
        return loss
    cls = {"ppo": TGPPOLoss, "ac": TGACLoss, "pg": TGPGLoss}[algo_cfg.name]
    loss = cls(
        models.actor, models.critic, models.adversary,
        clip_epsilon=algo_cfg.clip_epsilon,
        clip_value=algo_cfg.clip_value,
        beta=adversary_cfg.beta if tg else 0.0,
        collection=adversary_cfg.collection if tg else "nominal",
        adversary_clip_epsilon=adversary_cfg.get("clip_epsilon") if tg else None,
        **common,
    )
    estimator = dict(gamma=algo_cfg.gamma, lmbda=algo_cfg.lmbda)
    if tg:
        estimator.update(
            ratio_clip=adversary_cfg.ratio_clip,
            state_correction=adversary_cfg.state_correction,
            state_ratio_clip=adversary_cfg.state_ratio_clip,
        )
    loss.make_value_estimator(**estimator)
    return loss


def make_fused_objective(
    algo_cfg: Any, adversary_cfg: Any, models: Models, loss: nn.Module | None = None
) -> FusedPPOObjective:
    """The tensor-level minibatch objective equal to ``loss`` (``tests/test_fused.py``).

    Built *from* the loss module it stands in for
    (:meth:`~torchrl_tg.objectives.fused.FusedPPOObjective.from_loss`): keys, critic loss type,
    clip values, coefficients and the ``beta`` buffer are the loss's, read at every call. Pass the
    trainer's own ``loss`` so that a schedule applied to it (e.g. on ``loss.beta``) reaches the
    fused path; without it, one is built by :func:`make_loss` (the same numbers, but nothing
    written to another loss object would reach it). An option the fused path does not implement
    raises :class:`~torchrl_tg.objectives.fused.UnsupportedByFusedUpdate` naming it.
    """
    if loss is None:
        loss = make_loss(algo_cfg, adversary_cfg, models)
    return FusedPPOObjective.from_loss(
        loss, normalizer=models.normalizer, policy_head=models.policy_head,
        value_head=models.value_head,
    )


# ---------------------------------------------------------------------------------- optimisers
def make_optimizers(optim_cfg: Any, adversary_cfg: Any, models: Models) -> dict[str, torch.optim.Optimizer]:
    """One Adam per player: ``agent`` (actor + critic) and, with an adversary, ``adversary``."""
    agent_params = list({id(p): p for p in [*models.actor.parameters(), *models.critic.parameters()]}.values())
    # fused=True: one C++ kernel for the whole step (docs/results/overheads.md)
    opts = {"agent": torch.optim.Adam(agent_params, lr=optim_cfg.lr, eps=optim_cfg.eps, fused=True)}
    if models.adversary is not None:
        opts["adversary"] = torch.optim.Adam(
            [p for p in models.adversary.parameters() if p.requires_grad],
            lr=adversary_cfg.lr, eps=optim_cfg.eps, fused=True,
        )
    return opts


# -------------------------------------------------------------------------------------- logger
def read_wandb_run(run_dir: str | os.PathLike) -> dict | None:
    """A run folder's ``wandb_run.json`` (the wandb run's id, project, group, job type, mode and
    dir, written by :func:`make_logger`), or ``None`` (not trained with ``logger=wandb``)."""
    import json

    path = RunFolder(run_dir).wandb_run
    if not os.path.isfile(path):
        return None
    try:
        with open(path) as f:
            info = json.loads(f.read())
    except ValueError:
        return None
    return info if isinstance(info, dict) and info.get("id") else None


def wandb_credentials_available() -> bool:
    """Whether wandb can log in without asking: ``WANDB_API_KEY`` or a ``~/.netrc`` entry for its host.

    ``make_logger`` refuses ``logger.mode=online`` without one, so wandb never prompts for a key.

    Examples:
        >>> isinstance(wandb_credentials_available(), bool)
        True
    """
    if os.environ.get("WANDB_API_KEY"):
        return True
    import netrc
    from urllib.parse import urlparse

    host = urlparse(os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai")).hostname or "api.wandb.ai"
    try:
        entry = netrc.netrc(os.environ.get("NETRC")).authenticators(host)
    except (OSError, netrc.NetrcParseError):
        return False
    return bool(entry and entry[2])


def _mlflow_logger(logger_cfg: Any, *, run_name: str, log_dir: str, config: dict | None):
    from torchrl.record.loggers.mlflow import MLFlowLogger

    uri = os.environ.get("MLFLOW_TRACKING_URI")
    if not uri:  # the run folder's own file store (MLflow 3 asks for an opt-in to write one)
        uri = RunFolder(log_dir).mlruns.resolve().as_uri()
        os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
    logger = MLFlowLogger(exp_name=str(logger_cfg.project), tracking_uri=uri)
    import mlflow

    # TorchRL's MLFlowLogger starts the run (its tags go to the experiment): name it here
    mlflow.set_tags({"mlflow.runName": run_name, "job_type": str(logger_cfg.job_type)})
    if config:
        flat: dict[str, Any] = {}

        def walk(node: Any, prefix: str) -> None:
            if isinstance(node, dict):
                for k, v in node.items():
                    walk(v, f"{prefix}{k}.")
            else:
                flat[prefix[:-1]] = node

        walk(config, "")
        mlflow.log_params({k: str(v)[:500] for k, v in flat.items()})
    return logger


def make_logger(logger_cfg: Any, *, run_name: str, log_dir: str, config: dict | None = None):
    """TorchRL ``CSVLogger`` / ``TensorboardLogger`` / ``MLFlowLogger`` / ``WandbLogger`` (offline by
    default), or ``None``.

    CSV and TensorBoard write under ``<log_dir>/logs/<run name>/`` (TensorBoard: one event file,
    ``tensorboard --logdir`` on a sweep's folder shows every run). MLflow logs a run named
    ``run_name`` in experiment ``logger.project`` of ``$MLFLOW_TRACKING_URI``, else of the file store
    ``<log_dir>/mlruns``, with the flattened config as its parameters.

    wandb never prompts: ``WANDB_MODE`` is forced to ``offline`` unless ``mode=online``, and
    ``WANDB_SILENT``/``WANDB_DISABLE_CODE`` keep it quiet and local. ``logger.group`` and
    ``logger.job_type`` go to ``wandb.init`` (through TorchRL's ``WandbLogger`` keyword arguments);
    the run's id, project, group, job type, mode and folder are written to
    ``<log_dir>/wandb_run.json`` (:class:`~torchrl_tg.run_folder.RunFolder`), where the evaluation finds them. A run
    continued in the same folder (its checkpoint present, whatever stopped it) continues the same
    wandb run (same id); rows logged past that checkpoint stay in the killed process's files.
    """
    if logger_cfg.backend == "none":
        return None
    if logger_cfg.backend == "csv":
        from torchrl.record.loggers import CSVLogger

        return CSVLogger(exp_name=run_name, log_dir=str(RunFolder(log_dir).logs))
    if logger_cfg.backend == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name=run_name, log_dir=str(RunFolder(log_dir).logs))
    if logger_cfg.backend == "mlflow":
        return _mlflow_logger(logger_cfg, run_name=run_name, log_dir=log_dir, config=config)
    import json

    from torchrl.record.loggers import WandbLogger

    if logger_cfg.mode == "online" and not wandb_credentials_available():
        from torchrl_tg.training.config import ConfigError

        # wandb would otherwise prompt for a key in a terminal (or hang a batch job waiting for one)
        raise ConfigError(
            "logger.mode=online needs a Weights & Biases API key (WANDB_API_KEY, or a `wandb login` "
            "entry in ~/.netrc), and none was found; use logger.mode=offline (the default) and "
            "`wandb sync <run dir>/wandb/offline-run-*` later"
        )
    os.environ["WANDB_MODE"] = logger_cfg.mode
    os.environ.setdefault("WANDB_SILENT", "true")
    os.environ.setdefault("WANDB_DISABLE_CODE", "true")
    group = getattr(logger_cfg, "group", None)  # a DictConfig or a LoggerConfig (older configs lack both)
    job_type = getattr(logger_cfg, "job_type", None) or "train"
    previous = read_wandb_run(log_dir) if RunFolder(log_dir).checkpoint.is_file() else None
    logger = WandbLogger(
        exp_name=run_name,
        offline=logger_cfg.mode != "online",
        save_dir=log_dir,
        id=previous["id"] if previous else None,
        project=logger_cfg.project,
        config=config,
        mode=logger_cfg.mode,
        group=None if group is None else str(group),
        job_type=str(job_type),
        # a new run even while another is active (the seeds of num_seeds > 1 in one process; wandb's
        # default would hand every seed's logger the first seed's run)
        reinit="create_new",
    )
    run = logger.experiment
    info = {"id": run.id, "project": logger_cfg.project, "group": None if group is None else str(group),
            "job_type": str(job_type), "name": run_name, "mode": logger_cfg.mode,
            "dir": os.path.abspath(log_dir)}
    with open(RunFolder(log_dir).wandb_run, "w") as f:
        f.write(json.dumps(info, indent=2))
    return logger
