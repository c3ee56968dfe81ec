"""Trainer hooks for the transition adversary: its size diagnostics and a low-ESS warning.

:class:`AdversaryDiagnosticsHook` is registered on two stages of a
:class:`~torchrl_tg.training.trainer.Trainer`: on ``on_batch`` it keeps the collected batch and
a copy of its unscaled reward; on ``add_metrics`` (after the batch's update, before logging) it
returns :func:`~torchrl_tg.objectives.diagnostics.adversary_diagnostics` of that batch (computed with
the adversary and estimator *as the agent's update used them*, i.e. as of :meth:`Trainer.prepare`),
plus ``adversary/beta``, and warns once when the effective sample size of the estimator's ratio
products falls below ``ess_warning``, with advice.

Examples:
    >>> import torch
    >>> hook = AdversaryDiagnosticsHook(None, beta=torch.tensor(0.5), gamma=0.99, lmbda=0.95)
    >>> hook(None) is None  # no batch seen yet
    True
"""

from __future__ import annotations

import warnings
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_tg.objectives.diagnostics import adversary_diagnostics, estimator_horizon
from torchrl_tg.objectives.kl_budget import DEFAULT_MAX_PRODUCT, recommended_ratio_clip


class LowESSWarning(UserWarning):
    """The ratio products of the agent's estimator have degenerated (few samples carry the weight)."""


class AdversaryDiagnosticsHook:
    """``on_batch`` + ``add_metrics`` hook: ``adversary/`` size diagnostics once per batch.

    Args:
        adversary: the :class:`~torchrl_tg.modules.TransitionAdversary`.

    Keyword Args:
        beta (Tensor, optional): the loss's ``beta`` buffer, logged as ``adversary/beta``.
        gamma, lmbda (float): the estimator's parameters.
        ratio_clip (float, optional): the estimator's per-step truncation.
        collection (str): ``"nominal"`` or ``"adversarial"``.
        ess_warning (float, optional): warn (once) when ``adversary/ess_horizon`` falls below it.

    Register it with :meth:`register`.
    """

    def __init__(self, adversary: Any, *, beta: torch.Tensor | None = None, gamma: float, lmbda: float,
                 ratio_clip: float | None = None, collection: str = "nominal",
                 ess_warning: float | None = 0.05) -> None:
        if ess_warning is not None and not 0 < ess_warning < 1:
            raise ValueError(f"ess_warning must be in (0, 1) or None, got {ess_warning!r}")
        self.adversary, self.beta = adversary, beta
        self.gamma, self.lmbda = float(gamma), float(lmbda)
        self.ratio_clip, self.collection, self.ess_warning = ratio_clip, collection, ess_warning
        self.warned = False
        self._batch: TensorDictBase | None = None
        self._reward: torch.Tensor | None = None

    def register(self, trainer: Any) -> AdversaryDiagnosticsHook:
        """Registers :meth:`on_batch` on ``on_batch`` and the hook itself on ``add_metrics``."""
        trainer.register_op("on_batch", self.on_batch)
        trainer.register_op("add_metrics", self)
        return self

    def on_batch(self, batch: TensorDictBase) -> None:
        """Keeps the batch (the estimator writes its outputs into it) and its unscaled reward."""
        self._batch = batch
        self._reward = batch.get(("next", "reward")).detach().clone()

    def advice(self, ess: float) -> str:
        """The warning's text for an ESS of ``ess``."""
        clip = recommended_ratio_clip(self.gamma, self.lmbda)
        h = estimator_horizon(self.gamma, self.lmbda)
        return (
            f"adversary/ess_horizon={ess:.3g} is below adversary.ess_warning={self.ess_warning}: the "
            f"{h}-step transition-ratio products of the agent's estimator are dominated by a few samples, "
            "so its advantages (and the adversary's psi) are mostly noise. Remedies: lower "
            f"adversary.kl_target (or raise adversary.beta); set adversary.ratio_clip={clip:.3g} (bounds "
            f"every {h}-step product by {DEFAULT_MAX_PRODUCT:g}, at a bias toward the nominal kernel); or use "
            "adversary.collection=adversarial (the noise is drawn from p~, no ratios in the agent's "
            "estimate), the documented choice for large budgets (docs/method.md)."
        )

    def __call__(self, trainer: Any) -> dict[str, float] | None:
        if self._batch is None:
            return None
        batch, reward = self._batch, self._reward
        self._batch = self._reward = None
        with torch.no_grad():
            out = adversary_diagnostics(batch, self.adversary, gamma=self.gamma, lmbda=self.lmbda,
                                        ratio_clip=self.ratio_clip, collection=self.collection, reward=reward)
        if self.beta is not None:
            out["adversary/beta"] = float(self.beta)
        ess = out.get("adversary/ess_horizon")
        if self.ess_warning is not None and ess is not None:
            low = ess < self.ess_warning
            out["adversary/low_ess"] = float(low)
            if low and not self.warned:
                self.warned = True
                warnings.warn(self.advice(ess), LowESSWarning, stacklevel=2)
        return out
