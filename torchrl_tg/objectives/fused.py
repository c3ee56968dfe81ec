"""Tensor-level PPO minibatch objective, numerically equal to TorchRL's ``ClipPPOLoss``.

Why this exists: on a 2-core CPU, ``ClipPPOLoss.forward`` on a 64-sample minibatch with CleanRL's
64-64 MLPs costs about 2.3 ms, almost all of it TensorDict plumbing (cloning, key lookups,
functional parameter swaps, distribution construction), against about 0.3 ms for the same
arithmetic on tensors. CleanRL's schedule runs 320 minibatch updates per 2,048 frames, so the loss
alone caps training near 1,000 frames/s; ``torch.compile`` of the TorchRL loss did not help on CPU
(2.7 ms, after a 54 s compile). :class:`FusedPPOObjective` reads the batch *once* per iteration into
flat contiguous tensors (:meth:`FusedPPOObjective.gather`) and computes the same quantities per
minibatch with the same modules (normaliser, policy head, value head: no parameters of its own).
``tests/test_fused.py`` checks its losses and gradients against ``ClipPPOLoss``/``PPOLoss`` and, for
the transition-gradient terms, against :class:`~torchrl_tg.objectives.TGPPOLoss`.

The advantage (plain or ratio-weighted GAE) is still computed per batch by the TorchRL value
estimator of the matching loss module; only the per-minibatch part is fused. With an ``adversary``
the objective also returns ``loss_adversary``, the same transition-gradient surrogate as
:meth:`~torchrl_tg.objectives.TGPPOLoss.loss_adversary` (same function,
:func:`~torchrl_tg.objectives.functional.transition_gradient_surrogate`), evaluated from the
adversary's network on precomputed inputs.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn

from torchrl_tg.objectives.functional import effective_sample_size, transition_gradient_surrogate

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


class FusedPPOObjective(nn.Module):
    """PPO's clipped surrogate, value loss and entropy bonus on flat tensors.

    Matches ``ClipPPOLoss`` (``clip_epsilon`` set) or ``PPOLoss`` (``clip_epsilon=None``) with
    ``loss_critic_type="l2"``, optional value clipping and per-minibatch advantage standardisation
    (``(A - mean) / std.clamp_min(1e-6)``, unbiased std, as TorchRL); with an adversary it matches
    :class:`~torchrl_tg.objectives.TGPPOLoss` (advantage times ``state_weight`` before
    standardisation, and ``loss_adversary``).

    Args:
        normalizer: the shared :class:`~torchrl_tg.modules.ObservationNormalizer`.
        policy_head: normalised observation -> ``(loc, scale)`` (continuous) or ``logits``.
        value_head: normalised observation -> state value ``[N, 1]``.

    Keyword Args:
        discrete (bool): categorical policy over integer actions.
        clip_epsilon (float or None): PPO clip; ``None`` for the unclipped surrogate.
        clip_value (float or None): value clipping radius around the collected value.
        entropy_coeff (float): entropy bonus weight (0 disables the entropy term).
        critic_coeff (float): value-loss weight.
        normalize_advantage (bool): standardise the advantage per minibatch.
        adversary (TransitionAdversary, optional): adds ``loss_adversary`` and its diagnostics.
        beta (float): KL weight of the adversary's loss.
        collection (str): ``"nominal"`` (data from p) or ``"adversarial"`` (data from the
            adversary that collected it; its stored log-ratio is the behaviour kernel).

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import AddStateIndependentNormalScale
        >>> from torchrl_tg.modules import ObservationNormalizer
        >>> norm = ObservationNormalizer(3)
        >>> pol = nn.Sequential(nn.Linear(3, 2), AddStateIndependentNormalScale(2))
        >>> obj = FusedPPOObjective(norm, pol, nn.Linear(3, 1), discrete=False, clip_epsilon=0.2,
        ...                         clip_value=None, entropy_coeff=0.0, critic_coeff=0.5,
        ...                         normalize_advantage=True)
        >>> batch = TensorDict(observation=torch.randn(8, 3), action=torch.randn(8, 2),
        ...     action_log_prob=torch.randn(8), advantage=torch.randn(8, 1),
        ...     value_target=torch.randn(8, 1), state_value=torch.randn(8, 1), batch_size=[8])
        >>> data = obj.gather(batch)
        >>> out = obj(data, torch.arange(4))
        >>> sorted(k for k in out if k.startswith("loss_"))
        ['loss_critic', 'loss_objective']
    """

    def __init__(
        self,
        normalizer: nn.Module,
        policy_head: nn.Module,
        value_head: nn.Module,
        *,
        discrete: bool,
        clip_epsilon: float | None,
        clip_value: float | None,
        entropy_coeff: float,
        critic_coeff: float,
        normalize_advantage: bool,
        adversary: nn.Module | None = None,
        beta: float = 0.0,
        collection: str = "nominal",
    ) -> None:
        if collection not in ("nominal", "adversarial"):
            raise ValueError(f"collection must be 'nominal' or 'adversarial', got {collection!r}")
        if beta < 0:
            raise ValueError(f"beta must be >= 0, got {beta!r}")
        if clip_epsilon is not None and not clip_epsilon > 0:
            raise ValueError(f"clip_epsilon must be > 0 or None, got {clip_epsilon!r}")
        if clip_value is not None and not clip_value > 0:
            raise ValueError(f"clip_value must be > 0 or None, got {clip_value!r}")
        super().__init__()
        self.normalizer = normalizer
        self.policy_head = policy_head
        self.value_head = value_head
        self.discrete = discrete
        self.clip_epsilon = clip_epsilon
        self.clip_value = clip_value
        self.entropy_coeff = float(entropy_coeff)
        self.critic_coeff = float(critic_coeff)
        self.normalize_advantage = normalize_advantage
        self.adversary = adversary
        self.beta = float(beta)
        self.collection = collection

    #: batch entries read by :meth:`gather` (``state_weight`` only if present).
    keys = ("observation", "action", "action_log_prob", "advantage", "value_target", "state_value")

    def gather(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        """Flat contiguous tensors of the entries the objective reads, once per batch."""
        n = batch.numel()
        out = {k: batch.get(k).reshape(n, *batch.get(k).shape[batch.ndim :]).contiguous() for k in self.keys}
        if "state_weight" in batch.keys():
            out["state_weight"] = batch.get("state_weight").reshape(n, -1).contiguous()
        # the normalised observation is a pure function of the (frozen-for-this-batch) statistics
        out["observation_normalized"] = self.normalizer.normalize(out["observation"])
        if self.adversary is not None:
            flat = batch.reshape(n)
            adv = self.adversary
            out["adversary_input"] = adv.network_input(flat)
            # Per batch, the realised noise fixes each sample's cell and the theta-free part of its
            # log-ratio: log rho = log w_theta(cell) + offset (offset = -log P_nom(cell) in exact mode,
            # -log Phi-mass[xi +- eps] in thesis mode). Minibatches then need one log_softmax.
            noise = flat.get(("next", "transition_noise"))
            with torch.no_grad():
                dist = adv.dist_from_logits(adv.network(out["adversary_input"]).unflatten(
                    -1, (adv.velocity_dim, adv.num_sigma_points)))
                cells = dist._cells(noise)
                log_w = dist.log_weights.gather(-1, cells.unsqueeze(-1)).squeeze(-1)
                out["cells"] = cells.unsqueeze(-1)
                out["log_ratio_offset"] = (dist.log_ratio(noise).to(torch.float64) - log_w).to(noise.dtype)
            out["log_nominal_cell"] = torch.log_softmax(adv.nominal_logits.float(), -1)
            out["transition_advantage"] = flat.get("transition_advantage").reshape(n, 1)
            weight = flat.get("state_weight").reshape(n, 1)
            # done steps carry no noise (docs/CONTRACTS.md): no score term and no KL there
            out["adversary_weight"] = weight * (~flat.get(("next", "done"))).reshape(n, 1).to(weight.dtype)
            behaviour = flat.get("log_transition_ratio").reshape(n, 1)
            out["behaviour_log_ratio"] = (
                behaviour if self.collection == "adversarial" else torch.zeros_like(behaviour)
            )
            log_w = flat.get("log_cumulative_transition_ratio", None)
            if log_w is None or self.collection == "adversarial":
                log_w = torch.zeros_like(behaviour)
            out["ess"] = effective_sample_size(log_w)
        return out

    def adversary_loss(self, data: dict[str, torch.Tensor], idx: torch.Tensor) -> dict[str, Any]:
        """``loss_adversary`` and its diagnostics on the minibatch ``idx`` (as ``TGPPOLoss``)."""
        adv = self.adversary
        logits = adv.network(data["adversary_input"][idx]).unflatten(
            -1, (adv.velocity_dim, adv.num_sigma_points)
        )
        log_w = torch.log_softmax(logits, -1)  # [n, D, K]
        log_ratio = (log_w.gather(-1, data["cells"][idx]).squeeze(-1) + data["log_ratio_offset"][idx]).sum(
            -1, keepdim=True
        )
        kl = (log_w.exp() * (log_w - data["log_nominal_cell"])).sum((-1, -2)).unsqueeze(-1)
        # log p~ - log q: the nominal density cancels in both modes, leaving log-ratio differences
        per_sample = transition_gradient_surrogate(
            log_ratio, data["behaviour_log_ratio"][idx], data["transition_advantage"][idx],
            data["adversary_weight"][idx], transition_kl=kl, beta=self.beta,
        )
        with torch.no_grad():
            ratio = log_ratio.exp()
            diag = {"ratio_mean": ratio.mean(), "ratio_max": ratio.max(), "kl": kl.mean(),
                    "ess": data["ess"]}
        return {"loss_adversary": per_sample.mean(), **diag}

    def log_prob_and_entropy(self, obs_n: torch.Tensor, action: torch.Tensor):
        """Current log pi(a|s) ``[N]`` and entropy ``[N]`` from the policy head."""
        if self.discrete:
            logp_all = torch.log_softmax(self.policy_head(obs_n), -1)
            logp = logp_all.gather(-1, action.long().reshape(-1, 1)).squeeze(-1)
            entropy = -(logp_all.exp() * logp_all).sum(-1)
            return logp, entropy
        loc, scale = self.policy_head(obs_n)
        log_scale = scale.log()
        logp = (-((action - loc) ** 2) / (2 * scale**2) - log_scale - _LOG_SQRT_2PI).sum(-1)
        entropy = (0.5 + _LOG_SQRT_2PI + log_scale).sum(-1).expand_as(logp)
        return logp, entropy

    def forward(
        self, data: dict[str, torch.Tensor], idx: torch.Tensor, *, with_adversary: bool = True
    ) -> dict[str, Any]:
        """Losses and detached diagnostics on the minibatch ``idx`` of gathered ``data``.

        ``with_adversary=False`` skips the adversary's term (a step where only the agent learns).
        """
        obs_n = data["observation_normalized"][idx]
        action = data["action"][idx]
        old_logp = data["action_log_prob"][idx]
        adv = data["advantage"][idx]
        if "state_weight" in data:  # TG-PPO weights the advantage before standardising it
            adv = adv * data["state_weight"][idx]
        if self.normalize_advantage and adv.numel() > 1:
            adv = (adv - adv.mean()) / adv.std().clamp_min(torch.finfo(torch.float).resolution)
        logp, entropy = self.log_prob_and_entropy(obs_n, action)
        log_w = (logp - old_logp).unsqueeze(-1)
        gain1 = log_w.exp() * adv
        if self.clip_epsilon is not None:
            log_w_clip = log_w.clamp(math.log1p(-self.clip_epsilon), math.log1p(self.clip_epsilon))
            gain = torch.minimum(gain1, log_w_clip.exp() * adv)
            clip_fraction = (log_w_clip != log_w).float().mean()
        else:
            gain = gain1
            clip_fraction = torch.zeros(())
        value = self.value_head(obs_n)
        target = data["value_target"][idx]
        loss_value = (target - value) ** 2
        if self.clip_value is not None:
            old_v = data["state_value"][idx]
            clipped = old_v + (value - old_v).clamp(-self.clip_value, self.clip_value)
            loss_value = torch.maximum(loss_value, (target - clipped) ** 2)
        out: dict[str, Any] = {
            "loss_objective": -gain.mean(),
            "loss_critic": self.critic_coeff * loss_value.mean(),
        }
        if self.entropy_coeff > 0:
            out["loss_entropy"] = -self.entropy_coeff * entropy.mean()
        with torch.no_grad():
            out["clip_fraction"] = clip_fraction
            out["kl_approx"] = (old_logp - logp).mean()
            out["entropy"] = entropy.mean()
        if self.adversary is not None and with_adversary:
            out.update(self.adversary_loss(data, idx))
        return out
