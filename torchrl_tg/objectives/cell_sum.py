"""The one-step transition gradient summed over the sigma-point cells (a Rao-Blackwellised estimator).

The score-function transition gradient (Theorem 3) of the one-step term ``E_{p~}[r + gamma V(s')]``
uses the *one* noise the simulator drew: ``grad log p~(xi | s, a) * (r + gamma V(s') - V(s))``.
Because the kernel is a categorical over ``K`` cells per velocity dimension ``d``, the expectation
over dimension ``d``'s cell can be taken exactly instead:

    grad E[V(s')] = sum_d sum_k grad w_theta(k | s, a, d) * E[V(s') | xi_d in cell k]

with the other dimensions at their drawn values (an unbiased one-sample estimate of their
expectation) and ``E[. | cell k]`` estimated by one draw inside cell ``k`` (common to all ``k``: the
same uniform through each cell's inverse CDF; thesis mode: the sigma point itself). The next state
under cell ``k`` is the drawn next observation with velocity entry ``d`` moved by the difference of
the noises: the noise is added to the simulator's velocity after the step and the observation reads
that velocity (:mod:`torchrl_tg.envs.simulators`' table), so no simulator call is needed, only
``D x K`` critic evaluations per visited step. The reward of the step does not depend on its noise
(NoisyVelocity perturbs after the reward is computed) and drops out.

This replaces the score function's sampled-cell factor by the critic's value at every cell, so its
variance carries none of the noise draw's ``log p~`` score (measured against the score-function
estimator in ``tests/test_cell_sum.py``); it is biased exactly as far as the critic is wrong. It is the
gradient of the one-step robust Bellman backup ``min_{p~} E_{p~}[V(s')] + beta KL`` that the learned
adversary of a frozen policy (:mod:`torchrl_tg.evaluation.attack`) descends. Neither TorchRL nor the
thesis has it (issue 9, item 4).

Examples:
    >>> import torch
    >>> from torchrl_tg.modules import make_transition_adversary
    >>> from torchrl_tg.objectives.cell_sum import cell_next_observations, cell_sum_surrogate
    >>> adv = make_transition_adversary(3, 1, 2, std=0.1, num_sigma_points=5)
    >>> dist = adv.dist_from_logits(torch.zeros(4, 2, 5))
    >>> cells = dist.cell_noise(torch.full((4, 2), 0.5, dtype=torch.float64))   # [B, D, K]
    >>> obs = cell_next_observations(torch.zeros(4, 3), torch.zeros(4, 2), cells, (1, 2))
    >>> obs.shape
    torch.Size([4, 2, 5, 3])
    >>> value = obs[..., 1] - obs[..., 2]            # a critic: V(s') = v_1 - v_2
    >>> cell_sum_surrogate(dist.log_weights, value).shape
    torch.Size([4, 1])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

__all__ = ["cell_next_observations", "cell_sum_surrogate"]


def cell_next_observations(
    next_observation: torch.Tensor,
    noise: torch.Tensor,
    cell_noise: torch.Tensor,
    observation_indices: Sequence[int | None],
    clip: tuple[float, float] | None = None,
) -> torch.Tensor:
    """The next observation with velocity dimension ``d``'s noise replaced by each cell's.

    Args:
        next_observation (Tensor): ``[*B, O]`` the (perturbed) next observations.
        noise (Tensor): ``[*B, D]`` the noise drawn at that step.
        cell_noise (Tensor): ``[*B, D, K]`` a noise value per dimension and cell
            (:meth:`~torchrl_tg.modules.adversary.SigmaPointKernel.cell_noise`).
        observation_indices (sequence of int or None): the observation index carrying each of the
            ``D`` noised velocities (``None``: not observed; that dimension's ``K`` observations
            are all ``next_observation``).
        clip (tuple of float, optional): the bounds the env clips observed velocities to (Hopper,
            Walker2d: +-10); the moved entry is clipped to them.

    Returns:
        ``[*B, D, K, O]``: entry ``[..., d, k, :]`` is ``next_observation`` with observation index
        ``observation_indices[d]`` moved by ``cell_noise[..., d, k] - noise[..., d]``.
    """
    D, K = cell_noise.shape[-2:]
    if noise.shape[-1] != D or len(observation_indices) != D:
        raise ValueError(f"cell_next_observations: {D} noise dimensions in cell_noise, {noise.shape[-1]} in noise "
                         f"and {len(observation_indices)} observation indices; they must agree.")
    obs = next_observation.unsqueeze(-2).unsqueeze(-2).expand(*next_observation.shape[:-1], D, K,
                                                              next_observation.shape[-1]).clone()
    delta = (cell_noise - noise.unsqueeze(-1)).to(obs.dtype)
    for d, i in enumerate(observation_indices):
        if i is None:
            continue
        moved = obs[..., d, :, i] + delta[..., d, :]
        obs[..., d, :, i] = moved if clip is None else moved.clamp(clip[0], clip[1])
    return obs


def cell_sum_surrogate(cell_log_probs: torch.Tensor, cell_values: torch.Tensor) -> torch.Tensor:
    """``sum_d sum_k w_theta(k | d) * c[d, k]``, ``[*B, 1]``: its gradient is the cell-sum estimator.

    ``c`` (no gradient) is centred per dimension on its mean over the cells, which leaves the
    gradient unchanged (``sum_k grad w_k = 0``) and keeps the value near zero.

    Args:
        cell_log_probs (Tensor): ``[*B, D, K]`` the adversary's ``log w_theta`` (with gradient).
        cell_values (Tensor): ``[*B, D, K]`` the continuation value of each cell (e.g.
            ``gamma * (1 - terminated) * V(s'_{d,k})``).
    """
    if cell_log_probs.shape != cell_values.shape:
        raise ValueError(f"cell_sum_surrogate: cell_log_probs {tuple(cell_log_probs.shape)} and cell_values "
                         f"{tuple(cell_values.shape)} must have the same [*B, D, K] shape.")
    c = cell_values.detach().to(cell_log_probs.dtype)
    c = c - c.mean(-1, keepdim=True)
    return (cell_log_probs.exp() * c).sum((-2, -1)).unsqueeze(-1)
