"""How large is the adversary? Per-batch diagnostics of the transition adversary and its estimator.

:func:`adversary_diagnostics` reads one collected batch ``[*B, T]`` after the value estimator has run
(so it holds the adversary's ``"transition_logits"``, ``"transition_kl"`` and
``"log_transition_ratio"`` for every step) and returns, under ``adversary/``:

- ``kl_mean``, ``kl_median``, ``kl_p90``, ``kl_max``: ``KL(p~ || p)`` per visited ``(s, a)``, summed
  over the velocity dimensions, over the batch's steps that are not done (a done step carries no
  noise, ``docs/CONTRACTS.md``);
- ``shift_sigma_d{i}``: the mean noise shift ``E_{p~}[xi_i | s, a] / std`` per velocity dimension,
  averaged over the same steps (signed); ``shift_sigma_abs`` (mean over steps and dimensions of its
  absolute value) and ``shift_sigma_max`` (largest absolute value); the cell grid caps it at
  :func:`max_shift_sigma` (4.34 for ``K = 9``);
- ``ess_horizon``: the normalised effective sample size ``(sum W)^2 / (N sum W^2)`` of the products
  ``W_t = prod_{i=t}^{t+H-1} rho_i`` over the estimator's horizon ``H = ceil(1 / (1 - gamma lambda))``
  (17 for 0.99 / 0.95; cut at episode ends, per-step truncated at ``ratio_clip`` as the estimator
  truncates them), i.e. of the weights the ratio-weighted GAE actually multiplies TD errors by;
  ``ratio_sq_horizon`` is ``mean W_t^2`` (1 at the nominal kernel; ``1 / ess`` roughly);
- ``return_nominal``, ``return_adversarial``, ``return_gap``: the discounted return-to-go, in the
  env's reward units, averaged over the batch's steps whose episode ends inside the batch, under p
  and under p~ (per-decision importance weighting with the untruncated ratios, Eq. 3.11), and their
  difference (nominal minus adversarial: how much the adversary costs the agent, by the agent's own
  estimator). In adversarial collection the data come from p~ and the weights are inverted.
  ``return_weight_ess`` is the normalised ESS of those weights' products over the horizon: read the
  weighted one of the two returns only while it is healthy (in adversarial collection
  ``ess_horizon`` is 1, since the agent's estimator uses no ratios, but p's return is weighted).

``docs/method.md`` ("Reading the adversary's diagnostics") says how to read them.

Examples:
    >>> round(max_shift_sigma(9), 2)
    4.34
"""

from __future__ import annotations

import functools
import math
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_tg.modules.sigma_points import SIGMA_POINT_SPACING, cell_edges

__all__ = [
    "adversary_diagnostics",
    "cell_mean_offsets",
    "estimator_horizon",
    "horizon_log_products",
    "max_shift_sigma",
]


#: :func:`estimator_horizon` when ``gamma lambda = 1`` (longer than any batch).
_UNBOUNDED_HORIZON = 10**9


@functools.lru_cache(maxsize=16)
def _cell_means(num_sigma_points: int, ratio_mode: str) -> tuple[float, ...]:
    if ratio_mode == "thesis":  # p~ puts its mass on the sigma points themselves
        h = (num_sigma_points - 1) // 2
        return tuple(n * SIGMA_POINT_SPACING for n in range(-h, h + 1))
    lo, hi = cell_edges(num_sigma_points, 1.0)
    # E[Z | lo < Z <= hi] = (phi(lo) - phi(hi)) / (Phi(hi) - Phi(lo)); computed on the lower half
    # (masses away from 1) and mirrored, so the outer cells are exact far in the tail.
    phi = lambda x: torch.exp(-0.5 * x * x) / math.sqrt(2 * math.pi)  # noqa: E731
    means = (phi(lo) - phi(hi)) / (torch.special.ndtr(hi) - torch.special.ndtr(lo))
    k = num_sigma_points
    means = torch.where(torch.arange(k) > k // 2, -means.flip(0), means)
    means[k // 2] = 0.0
    return tuple(float(m) for m in means)


def cell_mean_offsets(num_sigma_points: int, ratio_mode: str = "exact", *, dtype=torch.float64) -> torch.Tensor:
    """The noise's mean in each cell under the adversary, in units of ``std``, ``[K]``.

    Exact mode: the mean of the standard normal truncated to the cell (the adversary reweights
    whole cells and keeps the Gaussian shape inside each); thesis mode: the sigma points.

    Examples:
        >>> cell_mean_offsets(3).round(decimals=4)
        tensor([-1.2066,  0.0000,  1.2066], dtype=torch.float64)
    """
    if ratio_mode not in ("exact", "thesis"):
        raise ValueError(f"ratio_mode must be 'exact' or 'thesis', got {ratio_mode!r}")
    return torch.tensor(_cell_means(int(num_sigma_points), ratio_mode), dtype=dtype)


def max_shift_sigma(num_sigma_points: int = 9, ratio_mode: str = "exact") -> float:
    """The largest mean shift (in ``std``) an adversary on the cell grid can reach: all mass on an
    outer cell. ``K = 9``, exact mode: 4.34 (the outer cell starts at ``3.5 sqrt(2 ln 2) = 4.12``)."""
    return float(cell_mean_offsets(num_sigma_points, ratio_mode)[-1])


def estimator_horizon(gamma: float, lmbda: float) -> int:
    """``H = ceil(1 / (1 - gamma lambda))``, the effective length of the GAE trace (17 for 0.99/0.95;
    unbounded, 10^9, when ``gamma lambda = 1``).

    Examples:
        >>> estimator_horizon(0.99, 0.95), estimator_horizon(0.99, 0.0)
        (17, 1)
    """
    gl = float(gamma) * float(lmbda)
    if not 0 <= gl <= 1:
        raise ValueError(f"gamma * lmbda must be in [0, 1], got {gl}")
    if gl > 1 - 1e-9:
        return _UNBOUNDED_HORIZON  # the trace runs to the episode's end
    return max(1, math.ceil(1.0 / (1.0 - gl) - 1e-9))


def horizon_log_products(
    log_ratio: torch.Tensor, done: torch.Tensor, horizon: int, *, ratio_clip: float | None = None
) -> torch.Tensor:
    """``log W_t = sum_{i=t}^{t+H-1} log min(rho_i, ratio_clip)``, stopped after a done step.

    The window of step ``t`` ends at the first done at or after ``t`` (the GAE trace does not cross
    episode boundaries) or at the batch end; a done step's own ratio is 1 (no noise is applied on
    it, ``docs/CONTRACTS.md``), as in the estimator.

    Args:
        log_ratio (Tensor): ``log rho_t``, ``[*B, T, 1]`` (time at ``-2``).
        done (Tensor): ``("next", "done")``, same shape.
        horizon (int): ``H >= 1``.

    Keyword Args:
        ratio_clip (float, optional): per-step truncation, as the estimator's.

    Examples:
        >>> import torch
        >>> lr = torch.log(torch.tensor([2.0, 2.0, 2.0, 2.0])).view(4, 1)
        >>> done = torch.tensor([False, True, False, False]).view(4, 1)
        >>> [round(w, 6) for w in horizon_log_products(lr, done, 3).exp().view(-1).tolist()]
        [2.0, 1.0, 4.0, 2.0]
    """
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    lr = log_ratio.to(torch.float64)
    if ratio_clip is not None:
        lr = lr.clamp_max(math.log(ratio_clip))
    lr = lr.masked_fill(done.bool(), 0.0)
    alive = torch.ones_like(lr, dtype=torch.bool)
    total = torch.zeros_like(lr)
    not_done = ~done.bool()
    t_len = lr.shape[-2]
    for k in range(min(horizon, t_len)):
        # step t + k contributes while no done occurred in t .. t+k-1
        shifted = torch.zeros_like(lr)
        shifted[..., : t_len - k, :] = lr[..., k:, :]
        total = total + torch.where(alive, shifted, torch.zeros_like(shifted))
        nd = torch.zeros_like(alive)
        nd[..., : t_len - k, :] = not_done[..., k:, :]
        alive = alive & nd
    return total


def _normalised_ess(log_w: torch.Tensor) -> float:
    lw = log_w.reshape(-1).to(torch.float64)
    if lw.numel() == 0:
        return float("nan")
    return float((2 * lw.logsumexp(0) - (2 * lw).logsumexp(0)).exp() / lw.numel())


def _episode_complete(done: torch.Tensor) -> torch.Tensor:
    """Whether a done occurs at or after each step in its row (its return-to-go is complete)."""
    d = done.bool().to(torch.int8)
    return d.flip(-2).cummax(-2).values.flip(-2).bool()


def _discounted_return(reward, done, log_weight, gamma):
    """``G_t = sum_k gamma^k W_{t,t+k} r_{t+k}`` within the episode (per-decision weighting)."""
    from torchrl_tg.objectives.functional import ratio_weighted_return

    g, _ = ratio_weighted_return(gamma, reward.to(torch.float64), done.bool(), log_weight.to(torch.float64))
    return g


def adversary_diagnostics(
    batch: TensorDictBase,
    adversary: Any,
    *,
    gamma: float,
    lmbda: float,
    ratio_clip: float | None = None,
    collection: str = "nominal",
    reward: torch.Tensor | None = None,
    prefix: str = "adversary/",
) -> dict[str, float]:
    """The adversary's size and the health of its estimator on one batch (see the module docstring).

    Args:
        batch (TensorDictBase): a collected batch ``[*B, T]`` after the value estimator ran (it
            holds the adversary's outputs); time is the last batch dimension.
        adversary: the :class:`~torchrl_tg.modules.TransitionAdversary` (its keys, ``std``,
            ``num_sigma_points`` and ``ratio_mode`` are read; it is not run).

    Keyword Args:
        gamma, lmbda (float): the estimator's discount and trace parameters.
        ratio_clip (float, optional): the estimator's per-step truncation.
        collection (str): ``"nominal"`` (data from p) or ``"adversarial"`` (data from p~).
        reward (Tensor, optional): the env's reward ``[*B, T, 1]`` before any scaling (default:
            the batch's ``("next", "reward")``).
        prefix (str): metric-name prefix.

    Returns:
        ``{name: float}``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_tg.modules import make_transition_adversary
        >>> adv = make_transition_adversary(3, 1, velocity_dim=2, std=0.1)
        >>> td = TensorDict(observation=torch.randn(1, 5, 3), action=torch.randn(1, 5, 1),
        ...                 batch_size=[1, 5])
        >>> td["next", "transition_noise"] = 0.1 * torch.randn(1, 5, 2)
        >>> td["next", "reward"] = torch.ones(1, 5, 1)
        >>> td["next", "done"] = torch.tensor([[False] * 4 + [True]]).unsqueeze(-1)
        >>> m = adversary_diagnostics(adv(td), adv, gamma=0.5, lmbda=1.0)
        >>> m["adversary/kl_max"], round(m["adversary/ess_horizon"], 6), m["adversary/return_gap"]
        (0.0, 1.0, 0.0)
    """
    if collection not in ("nominal", "adversarial"):
        raise ValueError(f"collection must be 'nominal' or 'adversarial', got {collection!r}")
    keys = adversary.tensor_keys
    done = batch.get(("next", "done"))
    valid = ~done.bool().squeeze(-1)
    out: dict[str, float] = {}

    kl = batch.get(keys.kl).detach().to(torch.float64).squeeze(-1)[valid]
    if kl.numel():
        q = torch.quantile(kl, torch.tensor([0.5, 0.9], dtype=torch.float64))
        out.update(kl_mean=float(kl.mean()), kl_median=float(q[0]), kl_p90=float(q[1]), kl_max=float(kl.max()))

    logits = batch.get(keys.logits).detach().to(torch.float64)  # [*B, T, D, K]
    means = cell_mean_offsets(adversary.num_sigma_points, adversary.ratio_mode).to(logits.device)
    shift = (torch.softmax(logits, -1) * means).sum(-1)[valid]  # [N, D], in units of std
    if shift.numel():
        for i, s in enumerate(shift.mean(0).tolist()):
            out[f"shift_sigma_d{i}"] = s
        out["shift_sigma_abs"] = float(shift.abs().mean())
        out["shift_sigma_max"] = float(shift.abs().max())

    log_ratio = batch.get(keys.log_ratio, None)
    if log_ratio is not None:
        log_ratio = log_ratio.detach().to(torch.float64).masked_fill(done.bool(), 0.0)
        estimator_ratio = log_ratio if collection == "nominal" else torch.zeros_like(log_ratio)
        log_w = horizon_log_products(estimator_ratio, done, estimator_horizon(gamma, lmbda), ratio_clip=ratio_clip)
        out["ess_horizon"] = _normalised_ess(log_w)
        out["ratio_sq_horizon"] = float((2 * log_w).exp().mean())
        r = (reward if reward is not None else batch.get(("next", "reward"))).detach()
        complete = _episode_complete(done)
        if bool(complete.any()):
            plain = _discounted_return(r, done, torch.zeros_like(log_ratio), gamma)
            # nominal data: weight by p~/p to get p~'s return; adversarial data: by p/p~ for p's
            weight = log_ratio if collection == "nominal" else -log_ratio
            weighted = _discounted_return(r, done, weight, gamma)
            nominal, adversarial = (plain, weighted) if collection == "nominal" else (weighted, plain)
            # the health of the weighted estimate: ESS of its (untruncated) weights over the horizon;
            # in adversarial collection ess_horizon is 1 (the agent uses no ratios) but p's return
            # is still importance-weighted, by p / p~
            out["return_weight_ess"] = _normalised_ess(
                horizon_log_products(weight, done, estimator_horizon(gamma, lmbda)))
            out["return_nominal"] = float(nominal[complete].mean())
            out["return_adversarial"] = float(adversarial[complete].mean())
            out["return_gap"] = out["return_nominal"] - out["return_adversarial"]
    return {prefix + k: v for k, v in out.items()}
