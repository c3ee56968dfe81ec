"""Adam over parameters stacked along a leading seed dimension, with a step count per seed.

A seed group (:mod:`torchrl_tg.training.seeds`) trains S agents' parameters as ``[S, ...]`` tensors
with one ``torch.optim.Adam``: Adam is elementwise, so that is S independent Adams, as long as every
seed steps on every call. torch's Adam keeps *one* step count per tensor, though (its bias
corrections ``1 - beta^t``), so it cannot skip a step for some seeds only. The adversary's early stop
(``adversary.kl_stop_ratio``) does exactly that: each seed's adversary stops when its own minibatch
KL exceeds the stop, and a single run with that seed would not step its optimiser again in that
batch. :class:`SeedMaskedAdam` is Adam (no weight decay, no amsgrad: what the package uses) with a
``[S]`` step count and a ``mask`` of the seeds that step; the others' parameters and moments stay
bitwise unchanged. Its state converts to and from each seed's own ``torch.optim.Adam`` state
(``step`` a 0-dim tensor), so checkpoints stay those of single runs.

Examples:
    >>> import torch
    >>> w = torch.zeros(2, 3, requires_grad=True)  # two seeds' parameters
    >>> opt = SeedMaskedAdam([w], lr=0.1)
    >>> w.grad = torch.ones(2, 3)
    >>> opt.step(mask=torch.tensor([True, False]))  # only seed 0 steps
    >>> w[:, 0].tolist(), opt.state[w]["step"].tolist()
    ([-0.10000000149011612, 0.0], [1.0, 0.0])
"""

from __future__ import annotations

from collections.abc import Iterable

import torch

__all__ = ["SeedMaskedAdam"]


class SeedMaskedAdam(torch.optim.Optimizer):
    """Adam on ``[S, ...]`` parameters whose seeds step independently (see the module docstring).

    Args:
        params: the stacked parameters (each with the seed dimension first, the same ``S``).

    Keyword Args:
        lr (float): learning rate. Defaults to ``1e-3``.
        betas (tuple of float): Adam's moment decays. Defaults to ``(0.9, 0.999)``.
        eps (float): added to the denominator. Defaults to ``1e-8``.

    The update is torch's (``m <- lerp(m, g, 1 - b1)``, ``v <- b2 v + (1 - b2) g^2``,
    ``p <- p - lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)``) with ``t`` per seed; it
    agrees with ``torch.optim.Adam`` (fused or not) to float32 rounding, not bitwise
    (``tests/test_seeds.py``).
    """

    def __init__(self, params: Iterable[torch.Tensor], *, lr: float = 1e-3,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        if not lr > 0 or not eps >= 0 or not all(0 <= b < 1 for b in betas):
            raise ValueError(f"SeedMaskedAdam: need lr > 0, eps >= 0 and betas in [0, 1), got {lr}, {eps}, {betas}")
        super().__init__(params, {"lr": lr, "betas": tuple(betas), "eps": eps})

    @torch.no_grad()
    def step(self, closure=None, *, mask: torch.Tensor | None = None) -> None:  # noqa: ARG002
        """One Adam step for the seeds where ``mask`` (``[S]`` bool; default all) is true."""
        for group in self.param_groups:
            b1, b2 = group["betas"]
            lr, eps = group["lr"], group["eps"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                S = p.shape[0]
                state = self.state[p]
                if not state:
                    state["step"] = torch.zeros(S, dtype=torch.float32)
                    state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                    state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                m = torch.ones(S, dtype=torch.bool) if mask is None else mask.to(torch.bool)
                if m.shape != (S,):
                    raise ValueError(f"SeedMaskedAdam: mask must have shape ({S},), got {tuple(m.shape)}")
                if not bool(m.any()):
                    continue
                shape = (S,) + (1,) * (p.dim() - 1)
                sel = m.reshape(shape)
                g, exp_avg, exp_avg_sq = p.grad, state["exp_avg"], state["exp_avg_sq"]
                state["step"] += m.to(state["step"].dtype)
                exp_avg.copy_(torch.where(sel, torch.lerp(exp_avg, g, 1 - b1), exp_avg))
                exp_avg_sq.copy_(torch.where(sel, exp_avg_sq * b2 + (1 - b2) * g * g, exp_avg_sq))
                t = state["step"].double()  # the bias corrections in double, as torch computes them
                step_size = (lr / (1 - b1**t)).to(p.dtype).reshape(shape)
                bias2_sqrt = (1 - b2**t).sqrt().to(p.dtype).reshape(shape)
                # seeds that never stepped have t = 0 (0/0 below); torch.where drops their entries
                update = step_size * exp_avg / (exp_avg_sq.sqrt() / bias2_sqrt + eps)
                p.sub_(torch.where(sel, update, torch.zeros((), dtype=p.dtype)))
