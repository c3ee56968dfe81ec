"""Config node for :class:`~torchrl_tg.modules.TransitionAdversary`, sized from the env.

The adversary's observation, action and velocity dimensions and its nominal ``std`` are properties
of the env (its specs and its :class:`~torchrl_tg.envs.NoisyVelocity`), so the node takes the env
instead of numbers typed by hand, which could silently disagree with it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from torchrl.envs import EnvBase
from torchrl.envs.batched_envs import BatchedEnvBase
from torchrl.trainers.algorithms.configs.modules import ModelConfig

from torchrl_tg.envs import find_noisy_velocity

__all__ = ["TransitionAdversaryConfig", "make_transition_adversary_from_env"]


@dataclass
class TransitionAdversaryConfig(ModelConfig):
    """Hydra node (``model: transition_adversary``) for the TG adversary.

    ``env`` is one worker's env, or a partial that builds one (in TorchRL's PPO layout:
    ``${training_env.create_env_fn}``); it is built, read and closed.

    Examples:
        >>> from hydra.utils import instantiate
        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> from torchrl_tg.envs import NoisyVelocity
        >>> env_fn = lambda: TransformedEnv(GymEnv("InvertedPendulum-v5"), NoisyVelocity(0.05))
        >>> adv = instantiate(TransitionAdversaryConfig(hidden_sizes=[8]), env=env_fn)
        >>> adv.std, adv.velocity_dim, adv.num_sigma_points
        (0.05, 2, 9)
    """

    env: Any = None
    num_sigma_points: int = 9  # K, odd, >= 3
    hidden_sizes: Any = field(default_factory=lambda: [64, 64])
    ratio_mode: str = "exact"  # exact | thesis
    std: float | None = None  # null: the env's NoisyVelocity std (a different value is refused)
    _target_: str = "torchrl_tg.adapters.torchrl_configs.modules.make_transition_adversary_from_env"

    def __post_init__(self) -> None:
        super().__post_init__()


def make_transition_adversary_from_env(
    env: EnvBase | Callable[[], EnvBase],
    *,
    num_sigma_points: int = 9,
    hidden_sizes: Any = (64, 64),
    ratio_mode: str = "exact",
    std: float | None = None,
    in_keys: Any = None,
    out_keys: Any = None,
    shared: bool = False,
):
    """Builds :func:`~torchrl_tg.modules.make_transition_adversary` with sizes read from ``env``.

    Observation size from ``observation_spec["observation"]``, action size from ``action_spec``
    (the number of actions for discrete ones), velocity size from
    ``observation_spec["transition_noise"]``, ``std`` from the env's NoisyVelocity.

    Raises:
        ValueError: ``env`` is a batched env (pass one worker's env), has no NoisyVelocity, or
            ``std`` differs from its noise std.
    """
    from torchrl_tg.modules import make_transition_adversary

    if in_keys is not None or out_keys is not None:
        raise ValueError(
            "transition_adversary: in_keys/out_keys are fixed by TransitionAdversary "
            "(docs/CONTRACTS.md); leave them null."
        )
    if env is None:
        raise ValueError(
            "transition_adversary: env is required (one worker's env or a partial building it, "
            "e.g. env: ${training_env.create_env_fn})."
        )
    built = not isinstance(env, EnvBase)
    if built:
        env = env()
    try:
        if isinstance(env, BatchedEnvBase):
            raise ValueError(
                "transition_adversary: env is a batched env; pass one worker's env instead "
                "(e.g. env: ${training_env.create_env_fn})."
            )
        noisy = find_noisy_velocity(env)
        if noisy is None:
            raise ValueError(
                "transition_adversary: the env has no NoisyVelocity transform (add "
                "transform: noisy_velocity to the worker env's transforms)."
            )
        # NoisyVelocity keeps std as a float32 buffer: recover the number as typed (0.05, not
        # 0.05000000074505806) from float32's shortest repr
        env_std = float(str(np.float32(noisy.std.item())))
        if std is not None and abs(float(std) - env_std) > 1e-12:
            raise ValueError(
                f"transition_adversary: std={std} differs from the env's NoisyVelocity std {env_std}; "
                "leave std null to read it from the env."
            )
        obs_dim = int(env.observation_spec["observation"].shape[-1])
        action_spec = env.action_spec
        if action_spec.dtype.is_floating_point:
            action_dim = int(action_spec.shape[-1])
        else:
            action_dim = int(action_spec.space.n)
        velocity_dim = int(env.observation_spec["transition_noise"].shape[-1])
    finally:
        if built:
            env.close()
    adversary = make_transition_adversary(
        obs_dim,
        action_dim,
        velocity_dim,
        std=env_std,
        num_sigma_points=num_sigma_points,
        hidden_sizes=tuple(int(h) for h in hidden_sizes),
        ratio_mode=ratio_mode,
    )
    return adversary.share_memory() if shared else adversary
