"""A KL budget for the transition adversary: ``beta`` adapted by dual ascent on ``log beta``.

The thesis defines the uncertainty set as a KL ball around the nominal kernel (Objective 1) but trains
with a fixed penalty ``beta`` (Objective 2). A penalty's radius drifts with the reward scale (the
transition advantage ``psi`` is in normalised reward units), with the number of velocity dimensions
(the KL is summed over them) and with the training stage, and the map ``beta -> KL`` is steep. The
Lagrangian of Objective 1 restores the radius as the knob: the adversary minimises
``E[Q] + beta (KL - kl_target)`` over its parameters and ``beta >= 0`` *maximises* it, so

.. math::

    \\log\\beta \\leftarrow \\log\\beta + \\eta \\,
        \\mathrm{clip}\\Big(\\log\\frac{\\mathrm{KL}}{\\epsilon}, -\\log r, \\log r\\Big)

after each adversary turn (SAC adapts its temperature the same way: ``beta`` grows while the KL exceeds
the target ``epsilon`` and shrinks while it is below). The step is taken on ``log beta`` (``beta``
stays positive) and on the *log ratio* ``log(KL / eps)``, whose sign is that of the Lagrangian's
gradient ``KL - eps`` (same fixed point), so one learning rate ``eta`` serves budgets from 1e-3 to
1 nat. The error is symmetric and clipped at ``+-log r`` (``max_error_ratio``, default 10), so a
single noisy minibatch cannot throw ``beta`` to its bound, and the recovery after a burst (KL at
1/10 of the target) is as fast as the reaction to it (KL at 10x). The first version used the
relative error ``(KL - eps) / eps``, capped at +10 but bounded by -1 below: on Hopper
(``docs/results/kl_budget/``) ``beta`` then rose within a batch after a burst and took ~7 batches to
come back, so the KL sat far below target. ``beta`` is kept in ``[beta_min, beta_max]``.

``beta`` lives in the loss's buffer (``TGPPOLoss.beta``), which the controller writes in place, so the
loss-module path, the fused update and any TorchRL parameter scheduler see the same value; the
controller itself holds no state (its ``log beta`` is the buffer's), so a checkpoint of ``beta``
resumes it exactly.

Examples:
    >>> import torch
    >>> beta = torch.tensor(1.0)
    >>> ctl = KLBudgetController(beta, kl_target=0.01, lr=0.1)
    >>> round(ctl.step(0.03), 4)  # KL 3x the target: beta grows, by exp(0.1 * log 3) = 3 ** 0.1
    1.1161
    >>> round(float(beta), 4)  # written in place
    1.1161
    >>> round(ctl.step(0.0), 4)  # no KL at all: the clipped error -log 10 shrinks beta by 10 ** -0.1
    0.8866
"""

from __future__ import annotations

import math
from typing import Any

import torch

__all__ = ["DEFAULT_MAX_PRODUCT", "KLBudgetController", "kl_budget_target", "recommended_ratio_clip"]


def kl_budget_target(kl_target: float, *, per_dim: bool = False, velocity_dim: int | None = None) -> float:
    """The per-step KL (summed over velocity dimensions) that a budget asks for.

    Args:
        kl_target (float): nats per step, summed over dimensions, or per dimension when ``per_dim``.

    Keyword Args:
        per_dim (bool): ``kl_target`` is per velocity dimension; the summed target is
            ``kl_target * velocity_dim``.
        velocity_dim (int, optional): ``D``; required when ``per_dim``.

    Examples:
        >>> kl_budget_target(0.01), kl_budget_target(0.01, per_dim=True, velocity_dim=6)
        (0.01, 0.06)
    """
    if isinstance(kl_target, bool) or not isinstance(kl_target, (int, float)) or not kl_target > 0 \
            or not math.isfinite(kl_target):
        raise ValueError(f"kl_target must be a finite number > 0, got {kl_target!r}")
    if not per_dim:
        return float(kl_target)
    if isinstance(velocity_dim, bool) or not isinstance(velocity_dim, int) or velocity_dim < 1:
        raise ValueError(f"per_dim=True needs velocity_dim, an integer >= 1, got {velocity_dim!r}")
    return float(kl_target) * velocity_dim


class KLBudgetController:
    """Dual ascent on ``log beta`` so that the adversary's mean per-step KL tracks ``kl_target``.

    Args:
        beta (Tensor): the scalar buffer to adapt (``loss.beta``), written in place with ``copy_``.

    Keyword Args:
        kl_target (float): the target ``KL(p~ || p)`` per visited step, summed over the velocity
            dimensions (see :func:`kl_budget_target` for a per-dimension budget). ``> 0``.
        lr (float): dual step size ``eta`` on ``log beta`` per unit of ``log(KL / kl_target)``.
            Defaults to ``1e-3`` (with 320 adversary turns per batch, ``beta`` moves by at most a
            factor ``10^0.32 = 2.1`` per batch, either way).
        beta_min, beta_max (float): bounds on ``beta``. Defaults to ``1e-3`` and ``1e3``.
        max_error_ratio (float): ``r > 1``; the error ``log(KL / kl_target)`` is clipped to
            ``[-log r, log r]`` (a KL of zero counts as ``kl_target / r``). Defaults to ``10``.
        key (str): the loss output holding the minibatch's mean KL. Defaults to ``"kl"`` (what
            ``TGPPOLoss`` and ``FusedPPOObjective`` emit).

    As a :class:`~torchrl_tg.training.trainer.Trainer` ``after_minibatch`` hook it is called as
    ``ctl(trainer, losses, adversary_turn)`` after every minibatch step and steps only on the
    adversary's turns, from ``losses[key]`` (the KL at the adversary's parameters before that step).

    Examples:
        >>> import torch
        >>> beta = torch.tensor(0.5)
        >>> ctl = KLBudgetController(beta, kl_target=0.02, lr=0.05)
        >>> ctl(None, {"kl": torch.tensor(0.02)}, True)  # on target: unchanged
        >>> float(beta)
        0.5
        >>> ctl(None, {"kl": torch.tensor(5.0)}, False)  # not the adversary's turn: unchanged
        >>> float(beta)
        0.5
    """

    def __init__(
        self,
        beta: torch.Tensor,
        *,
        kl_target: float,
        lr: float = 1e-3,
        beta_min: float = 1e-3,
        beta_max: float = 1e3,
        max_error_ratio: float = 10.0,
        key: str = "kl",
    ) -> None:
        if not isinstance(beta, torch.Tensor) or beta.numel() != 1 or not beta.is_floating_point():
            raise TypeError(
                "beta must be the loss's floating-point scalar buffer (e.g. loss.beta), got "
                f"{type(beta).__name__}{'' if not isinstance(beta, torch.Tensor) else tuple(beta.shape)}"
            )
        self.kl_target = kl_budget_target(kl_target)
        for name, value in (("lr", lr), ("beta_min", beta_min), ("beta_max", beta_max),
                            ("max_error_ratio", max_error_ratio)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not max_error_ratio > 1:
            raise ValueError(f"max_error_ratio must be > 1, got {max_error_ratio!r}")
        if beta_min > beta_max:
            raise ValueError(f"beta_min={beta_min} must be <= beta_max={beta_max}")
        self.beta = beta
        self.lr = float(lr)
        self.beta_min, self.beta_max = float(beta_min), float(beta_max)
        self.max_log_error = math.log(float(max_error_ratio))
        self.key = key
        self.steps = 0

    @property
    def value(self) -> float:
        """The current ``beta``."""
        return float(self.beta)

    def step(self, kl: float | torch.Tensor) -> float:
        """One dual-ascent step from a measured mean KL; returns the new ``beta``.

        A non-finite KL is skipped (the trainer's non-finite check reports the loss that caused it).
        """
        kl = float(kl)
        if not math.isfinite(kl):
            return self.value
        cap = self.max_log_error
        error = -cap if kl <= 0 else min(max(math.log(kl / self.kl_target), -cap), cap)
        current = min(max(self.value, self.beta_min), self.beta_max)
        log_beta = math.log(current) + self.lr * error
        new = min(max(math.exp(log_beta), self.beta_min), self.beta_max)
        with torch.no_grad():
            self.beta.copy_(torch.as_tensor(new, dtype=self.beta.dtype))
        self.steps += 1
        return new

    def __call__(self, trainer: Any, losses: dict[str, torch.Tensor], adversary_turn: bool) -> None:
        if not adversary_turn:
            return
        kl = losses.get(self.key)
        if kl is None:
            raise KeyError(
                f"KLBudgetController reads the minibatch's KL from the loss output {self.key!r}, "
                f"which is missing (outputs: {sorted(losses)}); it needs a TG loss with an adversary"
            )
        self.step(kl.detach() if isinstance(kl, torch.Tensor) else kl)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(kl_target={self.kl_target}, lr={self.lr}, beta={self.value:.4g}, "
                f"bounds=[{self.beta_min}, {self.beta_max}])")


#: the cap on the horizon product ``W_H = prod rho_i`` that :func:`recommended_ratio_clip` enforces
#: (``c = 1000^(1/17) = 1.5`` at gamma 0.99, lambda 0.95), chosen from
#: ``docs/results/kl_budget/ratio_clip.md``: at 0.03-0.1 nats per step (6 velocity dims) it keeps
#: 84-96% of the adversary's shift visible to the estimator and raises the ESS of the 17-step products
#: (at 0.1: from 0.034 to 0.11); tighter clips (1.15-1.3) hide a third of the shift for little more ESS.
DEFAULT_MAX_PRODUCT = 1000.0


def recommended_ratio_clip(gamma: float, lmbda: float, *, max_product: float = DEFAULT_MAX_PRODUCT) -> float:
    """A per-step ratio clip ``c`` (V-trace's rho-bar) that bounds the estimator's products.

    Over the estimator's horizon ``H = ceil(1 / (1 - gamma lambda))``
    (:func:`~torchrl_tg.objectives.diagnostics.estimator_horizon`, 17 for 0.99 / 0.95), every
    truncated product ``prod_{i=t}^{t+H-1} min(rho_i, c)`` is at most ``c^H = max_product``, so no
    ``H``-step trace carries more than ``max_product`` times its nominal weight. The price is a bias
    toward the nominal kernel on the transitions the adversary makes more likely (``rho > c``); use
    it with nominal collection at budgets where the ESS of the products collapses (above about 0.03
    nats per step; none is needed at 0.01 and below), and switch to ``collection=adversarial``
    (no ratios in the agent's estimate) above about 0.1, where no clip keeps the ESS usable
    (measurements: ``docs/results/kl_budget/ratio_clip.md``).

    Args:
        gamma, lmbda (float): the estimator's discount and trace parameters.

    Keyword Args:
        max_product (float): the bound on the ``H``-step product, ``> 1``.

    Examples:
        >>> round(recommended_ratio_clip(0.99, 0.95), 3)  # 1000 ** (1 / 17)
        1.501
        >>> round(recommended_ratio_clip(0.99, 0.95, max_product=10.0), 3)
        1.145
    """
    from torchrl_tg.objectives.diagnostics import estimator_horizon

    if not (isinstance(max_product, (int, float)) and math.isfinite(max_product) and max_product > 1):
        raise ValueError(f"max_product must be a finite number > 1, got {max_product!r}")
    return float(max_product) ** (1.0 / estimator_horizon(gamma, lmbda))
