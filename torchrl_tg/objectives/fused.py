"""Tensor-level PPO minibatch objective, built from the TorchRL loss module it stands in for.

Why this exists: on CPU, ``ClipPPOLoss.forward`` on a 64-sample minibatch with CleanRL's 64-64
MLPs is almost all TensorDict plumbing (cloning, key lookups, functional parameter swaps,
distribution construction), several times the same arithmetic on tensors; CleanRL's schedule runs
320 minibatch updates per 2,048 frames, so the loss alone caps training speed, and ``torch.compile``
of the TorchRL loss did not help on CPU (the numbers: ``docs/results/overheads.md``). :class:`FusedPPOObjective` reads the batch *once* per iteration into
flat contiguous tensors (:meth:`FusedPPOObjective.gather`) and computes the same quantities per
minibatch with the same modules (normaliser, policy head, value head: no parameters of its own).

**One source of truth.** The objective is built *from* the reference loss
(:meth:`FusedPPOObjective.from_loss`): a :class:`~torchrl.objectives.ClipPPOLoss`,
:class:`~torchrl.objectives.PPOLoss` or :class:`~torchrl_tg.objectives.TGPPOLoss` (and its TG-AC /
TG-PG configurations). Its tensordict keys (``loss.tensor_keys``), critic loss type, clip values,
coefficients, advantage standardisation, collection mode and ``beta`` are the loss's, read at every
call (so ``loss.set_keys(...)``, ``loss.beta = ...`` or any schedule of the loss's buffers reaches
the fused path too). The adversary's part uses the adversary's public cell helpers
(:meth:`~torchrl_tg.modules.TransitionAdversary.cell_decomposition`, ...) and the loss's own
:meth:`~torchrl_tg.objectives.TGPPOLoss.adversary_surrogate`. Whatever the loss is configured to do
that the fused path does not implement raises :class:`UnsupportedByFusedUpdate` (a ``ValueError``)
naming the option, instead of training differently. ``tests/test_fused.py`` checks losses and
gradients against the loss module.

The advantage (plain or ratio-weighted GAE) is still computed per batch by the loss's value
estimator; only the per-minibatch part is fused.

**Seed groups.** With ``heads=`` (:class:`SeedHeads`: the heads on parameters stacked over S seeds,
:class:`~torchrl_tg.modules.StackedHead`) the same :meth:`FusedPPOObjective.forward` runs S seeds'
minibatches at once on ``[S, B, ...]`` rows, every reduction per seed
(:class:`~torchrl_tg.training.seeds.StackedUpdate`); without it, the single-run path is unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import ProbabilisticTensorDictModule
from tensordict.utils import unravel_key
from torch import nn
from torchrl.modules.distributions import IndependentNormal
from torchrl.objectives import ClipPPOLoss, PPOLoss

from torchrl_tg._kwargs import strict_kwargs
from torchrl_tg.objectives.functional import effective_sample_size
from torchrl_tg.objectives.tg_loss import TGPPOLoss

__all__ = ["FusedPPOObjective", "SeedHeads", "UnsupportedByFusedUpdate"]

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)
_CRITIC_LOSSES = ("l2", "l1", "smooth_l1")
# the validity masks a TorchRL loss with loss_mask_key="auto" applies (LossModule.loss_mask_key)
_AUTO_MASK_KEYS = (("collector", "mask"), "shifted_valid")


class UnsupportedByFusedUpdate(ValueError):
    """The loss is configured with an option the fused update does not implement."""


def _unsupported(option: str, fix: str) -> UnsupportedByFusedUpdate:
    return UnsupportedByFusedUpdate(
        f"{option} is not implemented by the fused update (FusedPPOObjective); set "
        f"algo.fused_update=false to train with the loss module itself, or {fix}."
    )


def _distance(target: torch.Tensor, value: torch.Tensor, kind: str) -> torch.Tensor:
    """TorchRL's ``distance_loss`` (``l2`` written as a square, which is the same number)."""
    if kind == "l2":
        return (target - value) ** 2
    if kind == "l1":
        return F.l1_loss(target, value, reduction="none")
    return F.smooth_l1_loss(target, value, reduction="none")


@dataclass
class SeedHeads:
    """S seeds' heads on stacked parameters: what :class:`FusedPPOObjective` calls with ``heads=``.

    Each maps ``[S, B, in]`` to its head's output per seed (e.g. a
    :class:`~torchrl_tg.modules.StackedHead`); ``adversary_network`` stands in for the adversary's
    ``network``. Given them, the objective reads ``[S, B, ...]`` rows (per-batch entries ``[S, ...]``)
    and reduces per seed: every output is ``[S]``.
    """

    policy_head: Callable[[torch.Tensor], Any]
    value_head: Callable[[torch.Tensor], torch.Tensor]
    adversary_network: Callable[[torch.Tensor], torch.Tensor] | None = None


def _mean(x: torch.Tensor, seeded: bool) -> torch.Tensor:
    """The mean over everything, or per seed (over all but the leading dimension) when ``seeded``."""
    return x.flatten(1).mean(1) if seeded else x.mean()


def _per_seed(v: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """``[S]`` values shaped to broadcast against ``like`` ``[S, ...]``."""
    return v.reshape(v.shape[:1] + (1,) * (like.ndim - 1))


def _rows(data: dict[str, torch.Tensor], idx: torch.Tensor | None):
    """``key -> data[key][idx]`` (``idx=None``: ``data`` holds the minibatch rows already)."""
    if idx is None:
        return data.__getitem__
    return lambda key: data[key][idx]


class FusedPPOObjective(nn.Module):
    """PPO's clipped surrogate, value loss and entropy bonus on flat tensors, from a loss module.

    Equal to ``loss(minibatch)`` for the ``loss`` it is built from (:meth:`from_loss`): the
    clipped (``ClipPPOLoss``) or unclipped (``PPOLoss``, ``TGPPOLoss(clip_epsilon=None)``)
    surrogate, the ``l2`` / ``l1`` / ``smooth_l1`` critic loss with optional value clipping, the
    entropy bonus, per-minibatch advantage standardisation (``(A - mean) / std.clamp_min(1e-6)``,
    unbiased std, as TorchRL), and for a :class:`~torchrl_tg.objectives.TGPPOLoss` the state weight
    (times the advantage, before standardisation) and ``loss_adversary``.

    Args:
        loss (ClipPPOLoss, PPOLoss or TGPPOLoss): the reference loss; its keys, coefficients,
            clip values, ``beta`` and adversary are used (read at every call, not copied).
        normalizer: the :class:`~torchrl_tg.modules.ObservationNormalizer` inside the loss's actor
            (and critic); its ``in_keys[0]`` is the observation key.
        policy_head: normalised observation -> ``(loc, scale)`` (``IndependentNormal`` actor) or
            ``logits`` (``Categorical`` actor); its parameters must be the actor's.
        value_head: normalised observation -> state value ``[N, 1]``; its parameters must be the
            critic's.

    Raises:
        UnsupportedByFusedUpdate: the loss uses an option the fused path does not implement
            (e.g. an asymmetric ``clip_epsilon``, ``reduction != "mean"``, per-head entropy
            coefficients, a ``TanhNormal`` actor, no critic); the message names it.
        ValueError: the heads are not the loss's modules.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule as Mod
        >>> from tensordict.nn import TensorDictSequential as Seq
        >>> from torchrl.modules import ProbabilisticActor, ValueOperator
        >>> from torchrl.modules.distributions import IndependentNormal
        >>> from torchrl.objectives import ClipPPOLoss
        >>> from torchrl_tg.modules import ObservationNormalizer
        >>> norm = ObservationNormalizer(3)
        >>> pol = nn.Sequential(nn.Linear(3, 2), AddStateIndependentNormalScale(2))
        >>> val = nn.Linear(3, 1)
        >>> actor = ProbabilisticActor(Seq(norm, Mod(pol, ["observation_normalized"], ["loc", "scale"])),
        ...     in_keys=["loc", "scale"], distribution_class=IndependentNormal, return_log_prob=True)
        >>> critic = Seq(norm, ValueOperator(val, in_keys=["observation_normalized"]))
        >>> loss = ClipPPOLoss(actor, critic, entropy_bonus=False, loss_critic_type="l2",
        ...                    normalize_advantage=True)
        >>> obj = FusedPPOObjective.from_loss(loss, normalizer=norm, policy_head=pol, value_head=val)
        >>> batch = TensorDict(observation=torch.randn(8, 3), action=torch.randn(8, 2),
        ...     action_log_prob=torch.randn(8), advantage=torch.randn(8, 1),
        ...     value_target=torch.randn(8, 1), state_value=torch.randn(8, 1), batch_size=[8])
        >>> data = obj.gather(batch)
        >>> out, ref = obj(data, torch.arange(4)), loss(batch[:4])
        >>> sorted(k for k in out if k.startswith("loss_"))
        ['loss_critic', 'loss_objective']
        >>> all(torch.allclose(out[k], ref[k]) for k in ("loss_objective", "loss_critic"))
        True
        >>> FusedPPOObjective.from_loss(ClipPPOLoss(actor, critic, reduction="sum"), normalizer=norm,
        ...                             policy_head=pol, value_head=val)
        Traceback (most recent call last):
        ...
        torchrl_tg.objectives.fused.UnsupportedByFusedUpdate: the loss's reduction='sum' is not implemented by the fused update (FusedPPOObjective); set algo.fused_update=false to train with the loss module itself, or build the loss with reduction='mean'.
    """

    @strict_kwargs()
    def __init__(
        self,
        loss: PPOLoss,
        normalizer: nn.Module,
        policy_head: nn.Module,
        value_head: nn.Module,
    ) -> None:
        discrete = self._validate(loss, normalizer, policy_head, value_head)
        super().__init__()
        self.normalizer = normalizer
        self.policy_head = policy_head
        self.value_head = value_head
        self.discrete = discrete
        self.adversary = getattr(loss, "adversary_network", None)
        # the loss is referenced, not registered: its parameters are the heads', and its buffers
        # (beta, coefficients, clip values) are read from it at every call
        self.__dict__["loss"] = loss
        self._has_critic = loss.critic_coeff is not None and float(loss.critic_coeff) > 0
        self._cache: dict[str, tuple[torch.Tensor, int, Any]] = {}

    @classmethod
    def from_loss(
        cls,
        loss: PPOLoss,
        *,
        normalizer: nn.Module,
        policy_head: nn.Module,
        value_head: nn.Module,
    ) -> FusedPPOObjective:
        """The fused objective equal to ``loss`` (see the class docstring)."""
        return cls(loss, normalizer, policy_head, value_head)

    # -- construction checks -------------------------------------------------------------------

    @staticmethod
    def _validate(loss, normalizer, policy_head, value_head) -> bool:
        """Refuses what the fused path does not implement; returns ``discrete``."""
        name = type(loss).__name__
        if not (isinstance(loss, TGPPOLoss) or type(loss) in (ClipPPOLoss, PPOLoss)):
            raise _unsupported(
                f"the loss class {name}",
                "use ClipPPOLoss, PPOLoss or TGPPOLoss (TGACLoss, TGPGLoss)",
            )
        kind = loss.loss_critic_type
        if kind not in _CRITIC_LOSSES:
            raise _unsupported(f"algo.loss_critic_type={kind}", f"use one of {', '.join(_CRITIC_LOSSES)}")
        if getattr(loss, "clip_epsilon_low", None) is not None:
            raise _unsupported(
                "an asymmetric clip_epsilon=(low, high)", "use a float algo.clip_epsilon"
            )
        checks = [
            (getattr(loss, "reduction", "mean") != "mean",
             f"the loss's reduction={loss.reduction!r}", "build the loss with reduction='mean'"),
            (bool(getattr(loss, "normalize_advantage_exclude_dims", ())),
             "normalize_advantage_exclude_dims", "leave it empty"),
            (getattr(loss, "advantage_norm", None) is not None,
             "advantage_norm (a ValueNorm)", "use normalize_advantage"),
            (bool(getattr(loss, "delay_actor", False)), "delay_actor=True", "leave it False"),
            (getattr(loss, "max_importance_ratio", None) is not None,
             "max_importance_ratio", "leave it None"),
            (getattr(loss, "_entropy_coeff_map", None) is not None,
             "a per-head entropy_coeff mapping", "use a float algo.entropy_coeff"),
            (loss.loss_mask_key not in ("auto", None),
             f"loss_mask_key={loss.loss_mask_key!r}", "leave it 'auto'"),
            (loss.critic_network is None,
             "a loss without a critic (critic_network=None)", "give the loss a critic"),
        ]
        for bad, option, fix in checks:
            if bad:
                raise _unsupported(option, fix)
        prob = [m for m in loss.actor_network.modules() if isinstance(m, ProbabilisticTensorDictModule)]
        dist_cls = getattr(prob[-1], "distribution_class", None) if prob else None
        if dist_cls is torch.distributions.Categorical:
            discrete = True
        elif dist_cls is IndependentNormal:
            discrete = False
        else:
            raise _unsupported(
                f"an actor with distribution_class={getattr(dist_cls, '__name__', dist_cls)}",
                "use IndependentNormal (continuous) or torch.distributions.Categorical (discrete)",
            )
        if prob[-1].distribution_kwargs:
            raise _unsupported(
                f"distribution_kwargs={dict(prob[-1].distribution_kwargs)!r} on the actor",
                "build the actor without them",
            )
        actor_params = {id(p) for p in loss.actor_network.parameters()}
        critic_params = {id(p) for p in loss.critic_network.parameters()}
        for head, params, role in (
            (policy_head, actor_params, "actor"), (value_head, critic_params, "critic")
        ):
            mine = {id(p) for p in head.parameters()}
            if not mine or not mine <= params:
                raise ValueError(
                    f"the {role} head given to FusedPPOObjective is not the loss's {role}: its "
                    f"parameters must be those of loss.{role}_network."
                )
        if not any(m is normalizer for m in loss.actor_network.modules()):
            raise ValueError(
                "normalizer is not the observation normaliser inside the loss's actor_network."
            )
        if loss.separate_losses and {id(p) for p in policy_head.parameters()} & {
            id(p) for p in value_head.parameters()
        }:
            raise _unsupported(
                "separate_losses=True with parameters shared by the policy and value heads",
                "use separate heads",
            )
        adversary = getattr(loss, "adversary_network", None)
        if adversary is not None:
            missing = [
                f for f in ("network_input", "logits_from_input", "cell_log_probs",
                            "cell_decomposition", "log_ratio_from_cell_log_probs",
                            "kl_from_cell_log_probs", "nominal_cell_log_probs")
                if not hasattr(adversary, f)
            ]
            if missing:
                raise _unsupported(
                    f"an adversary of type {type(adversary).__name__} (it lacks {', '.join(missing)})",
                    "use a torchrl_tg.modules.TransitionAdversary",
                )
        return discrete

    # -- values read from the loss -------------------------------------------------------------

    def _cached(self, name: str, fn):
        """``fn(value)`` of the loss's buffer ``name``, recomputed when it changes (in place or not)."""
        value = getattr(self.loss, name)
        hit = self._cache.get(name)
        if hit is None or hit[0] is not value or hit[1] != value._version:
            hit = (value, value._version, fn(float(value)))
            self._cache[name] = hit
        return hit[2]

    def _clip_bounds(self) -> tuple[float, float] | None:
        if getattr(self.loss, "_unclipped", False) or type(self.loss) is PPOLoss:
            return None
        return self._cached("clip_epsilon", lambda e: (math.log1p(-e), math.log1p(e)))

    def _clip_value(self) -> float | None:
        if getattr(self.loss, "clip_value", None) is None:
            return None
        return self._cached("clip_value", lambda v: v)

    @property
    def _observation_key(self):
        in_keys = getattr(self.normalizer, "in_keys", None)
        return in_keys[0] if in_keys else "observation"

    # -- per batch -----------------------------------------------------------------------------

    def gather(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        """Flat contiguous tensors of the entries the objective reads, once per batch.

        The entries are looked up under the loss's tensordict keys (``loss.tensor_keys``) and the
        adversary's noise key.
        """
        keys = self.loss.tensor_keys
        n = batch.numel()
        for mask in _AUTO_MASK_KEYS:
            if self.loss.loss_mask_key == "auto" and batch.get(mask, None) is not None:
                raise _unsupported(f"a batch with the validity mask {mask!r}", "drop the mask")

        def flat(key):
            value = batch.get(key)
            return value.reshape(n, *value.shape[batch.ndim :]).contiguous()

        out = {
            "observation": flat(self._observation_key),
            "action": flat(keys.action),
            "action_log_prob": flat(keys.sample_log_prob),
            "advantage": flat(keys.advantage),
            "value_target": flat(keys.value_target),
            "state_value": flat(keys.value),
        }
        state_weight_key = getattr(keys, "state_weight", None)
        if state_weight_key is not None and batch.get(state_weight_key, None) is not None:
            out["state_weight"] = batch.get(state_weight_key).reshape(n, -1).contiguous()
        # the normalised observation is a pure function of the (frozen-for-this-batch) statistics
        out["observation_normalized"] = self.normalizer.normalize(out["observation"])
        if self.adversary is not None:
            out.update(self._gather_adversary(batch.reshape(n), n))
        return out

    def _gather_adversary(self, flat: TensorDictBase, n: int) -> dict[str, torch.Tensor]:
        adv, keys, collection = self.adversary, self.loss.tensor_keys, self.loss.collection
        out = {"adversary_input": adv.network_input(flat)}
        # Per batch, the realised noise fixes each sample's cell and the theta-free part of its
        # log-ratio (log rho = log w_theta(cell) + offset): minibatches then need one log_softmax.
        with torch.no_grad():
            logits = adv.logits_from_input(out["adversary_input"])
            out["cells"], out["log_ratio_offset"] = adv.cell_decomposition(
                logits, flat.get(keys.transition_noise)
            )
        out["log_nominal_cell"] = adv.nominal_cell_log_probs(logits.dtype)
        out["transition_advantage"] = flat.get(keys.transition_advantage).reshape(n, 1)
        weight = flat.get(keys.state_weight).reshape(n, 1)
        done = flat.get(unravel_key(("next", keys.done))).reshape(n, 1)
        out["adversary_weight"] = self.loss.adversary_weight(weight, done, weight)
        behaviour = flat.get(keys.log_transition_ratio).reshape(n, 1)
        out["behaviour_log_ratio"] = (
            behaviour if collection == "adversarial" else torch.zeros_like(behaviour)
        )
        if self.loss.adversary_clip_epsilon is not None:  # log p~_old / p: the clip's anchor
            out["anchor_log_ratio"] = behaviour
        log_w = flat.get(keys.log_cumulative_ratio, None)
        if log_w is None or collection == "adversarial":
            log_w = torch.zeros_like(behaviour)
        out["ess"] = effective_sample_size(log_w)
        return out

    # -- per minibatch -------------------------------------------------------------------------

    #: entries of :meth:`gather`'s output that describe the whole batch (not indexed per minibatch)
    per_batch_keys = frozenset({"log_nominal_cell", "ess"})

    def minibatch(self, data: dict[str, torch.Tensor], idx: torch.Tensor) -> dict[str, torch.Tensor]:
        """Rows ``idx`` of every per-sample entry of gathered ``data`` (per-batch entries as they are).

        ``forward(self.minibatch(data, idx), None)`` equals ``forward(data, idx)``; a caller that
        batches the rows itself (several seeds' minibatches in one gather) passes ``idx=None``.
        """
        return {k: v if k in self.per_batch_keys else v[idx] for k, v in data.items()}

    def adversary_loss(self, data: dict[str, torch.Tensor], idx: torch.Tensor | None, *,
                       heads: SeedHeads | None = None) -> dict[str, Any]:
        """``loss_adversary`` and its diagnostics on the minibatch ``idx`` (as ``TGPPOLoss``).

        ``idx=None``: ``data`` already holds the minibatch's rows (:meth:`minibatch`). ``heads``:
        S seeds at once (see :meth:`forward`).
        """
        adv = self.adversary
        rows = _rows(data, idx)
        seeded = heads is not None
        network = heads.adversary_network if seeded else None
        log_w = adv.cell_log_probs(adv.logits_from_input(rows("adversary_input"), network))  # [(S,) n, D, K]
        log_ratio = adv.log_ratio_from_cell_log_probs(
            log_w, rows("cells"), rows("log_ratio_offset")
        )
        nominal = data["log_nominal_cell"]  # [K], or [S, K]
        kl = adv.kl_from_cell_log_probs(log_w, nominal.unsqueeze(1).unsqueeze(1) if seeded else nominal)
        # log p~ - log q: the nominal density cancels in both modes, leaving log-ratio differences
        per_sample = self.loss.adversary_surrogate(
            log_ratio, rows("behaviour_log_ratio"), rows("transition_advantage"),
            rows("adversary_weight"), kl,
            rows("anchor_log_ratio") if "anchor_log_ratio" in data else None,
        )
        with torch.no_grad():
            ratio = log_ratio.exp()
            ratio_max = ratio.flatten(1).amax(1) if seeded else ratio.max()
            diag = {"ratio_mean": _mean(ratio, seeded), "ratio_max": ratio_max, "kl": _mean(kl, seeded),
                    "ess": data["ess"]}
        return {"loss_adversary": _mean(per_sample, seeded), **diag}

    def log_prob_and_entropy(self, obs_n: torch.Tensor, action: torch.Tensor, policy_head=None):
        """Current log pi(a|s) ``[N]`` and entropy ``[N]`` from the policy head (or ``policy_head``)."""
        head = self.policy_head if policy_head is None else policy_head
        if self.discrete:
            logp_all = torch.log_softmax(head(obs_n), -1)
            logp = logp_all.gather(-1, action.long().reshape(*logp_all.shape[:-1], 1)).squeeze(-1)
            entropy = -(logp_all.exp() * logp_all).sum(-1)
            return logp, entropy
        loc, scale = head(obs_n)
        log_scale = scale.log()
        logp = (-((action - loc) ** 2) / (2 * scale**2) - log_scale - _LOG_SQRT_2PI).sum(-1)
        entropy = (0.5 + _LOG_SQRT_2PI + log_scale).sum(-1).expand_as(logp)
        return logp, entropy

    def forward(
        self, data: dict[str, torch.Tensor], idx: torch.Tensor | None, *, with_adversary: bool = True,
        heads: SeedHeads | None = None,
    ) -> dict[str, Any]:
        """Losses and detached diagnostics on the minibatch ``idx`` of gathered ``data``.

        ``idx=None``: ``data`` already holds the minibatch's rows (:meth:`minibatch`).
        ``with_adversary=False`` skips the adversary's term (a step where only the agent learns).
        ``heads`` (:class:`SeedHeads`): S seeds at once, from ``[S, B, ...]`` rows (``idx=None``) and
        stacked heads; every reduction (the means, the advantage standardisation) is then per seed
        and every output ``[S]``. Each seed's numbers are its own objective's, to float rounding.
        """
        loss = self.loss
        rows = _rows(data, idx)
        seeded = heads is not None
        obs_n = rows("observation_normalized")
        action = rows("action")
        old_logp = rows("action_log_prob")
        adv = rows("advantage")
        if "state_weight" in data:  # TG-PPO weights the advantage before standardising it
            adv = adv * rows("state_weight")
        if loss.normalize_advantage and (adv[0] if seeded else adv).numel() > 1:
            eps = torch.finfo(torch.float).resolution
            if seeded:
                flat = adv.flatten(1)
                adv = (adv - _per_seed(flat.mean(1), adv)) / _per_seed(flat.std(1).clamp_min(eps), adv)
            else:
                adv = (adv - adv.mean()) / adv.std().clamp_min(eps)
        logp, entropy = self.log_prob_and_entropy(obs_n, action, heads.policy_head if seeded else None)
        log_w = (logp - old_logp).unsqueeze(-1)
        gain1 = log_w.exp() * adv
        bounds = self._clip_bounds()
        if bounds is not None:
            log_w_clip = log_w.clamp(*bounds)
            gain = torch.minimum(gain1, log_w_clip.exp() * adv)
            clip_fraction = _mean((log_w_clip != log_w).float(), seeded)
        else:
            gain = gain1
            clip_fraction = torch.zeros(adv.shape[:1] if seeded else ())
        out: dict[str, Any] = {"loss_objective": -_mean(gain, seeded)}
        if self._has_critic:
            kind = loss.loss_critic_type
            value = (heads.value_head if seeded else self.value_head)(obs_n)
            target = rows("value_target")
            loss_value = _distance(target, value, kind)
            clip_value = self._clip_value()
            if clip_value is not None:
                old_v = rows("state_value")
                clipped = old_v + (value - old_v).clamp(-clip_value, clip_value)
                loss_value = torch.maximum(loss_value, _distance(target, clipped, kind))
            out["loss_critic"] = loss.critic_coeff * _mean(loss_value, seeded)
        if loss.entropy_bonus:
            out["loss_entropy"] = -loss.entropy_coeff * _mean(entropy, seeded)
        with torch.no_grad():
            out["clip_fraction"] = clip_fraction
            out["kl_approx"] = _mean(old_logp - logp, seeded)
            out["entropy"] = _mean(entropy, seeded)
        if self.adversary is not None and with_adversary:
            out.update(self.adversary_loss(data, idx, heads=heads))
        return out
