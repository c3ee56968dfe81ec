"""Deterministic evaluation episodes, optionally under an attacking noise source.

:func:`evaluate_policy` runs the training loop's periodic evaluation and an attack's report (one
``env.rollout`` per episode); the robustness evaluation of trained runs is :mod:`torchrl_tg.evaluation`.
"""

from __future__ import annotations

import torch
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

from torchrl_tg.stats import sample_stats


@torch.no_grad()
def evaluate_policy(
    env: EnvBase,
    policy: torch.nn.Module,
    *,
    episodes: int,
    max_steps: int,
    deterministic: bool = True,
) -> dict[str, float]:
    """Runs ``episodes`` full episodes of ``policy`` in ``env`` and returns return statistics.

    Uses TorchRL's ``env.rollout`` with ``break_when_any_done=True``, one episode per call, so each
    episode starts from a fresh reset. ``deterministic=True`` takes the distribution's mode/mean.

    Returns:
        ``{"return_mean", "return_std", "return_sem", "length_mean", "episodes"}``.
    """
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    returns, lengths = [], []
    with set_exploration_type(exploration):
        for _ in range(episodes):
            td = env.rollout(max_steps, policy, break_when_any_done=True, auto_cast_to_device=True)
            returns.append(float(td["next", "reward"].sum()))
            lengths.append(int(td.shape[-1]))
    r = sample_stats(returns, undefined=0.0)  # one episode: spread reported as 0
    return {
        "return_mean": r.mean,
        "return_std": r.std,
        "return_sem": r.sem,
        "length_mean": sum(lengths) / len(lengths),
        "episodes": len(returns),
    }
