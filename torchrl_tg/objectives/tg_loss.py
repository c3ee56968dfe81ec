"""Transition-gradient losses: TG-PPO (Algorithm 3), TG-AC (Algorithm 2) and TG-PG (Algorithm 1).

(Over 600 lines because TG-PPO, TG-AC and TG-PG are one implementation with three thin subclasses.)

One shared :class:`TGPPOLoss` (a :class:`torchrl.objectives.ClipPPOLoss` subclass) holds the two
players' objectives; TG-AC and TG-PG are *configurations* of it, exposed as the thin subclasses
:class:`TGACLoss` and :class:`TGPGLoss` that only change defaults:

============  ==================  ==========================================  ======================
loss          policy surrogate    value estimator (:class:`RatioWeightedGAE`)  critic
============  ==================  ==========================================  ======================
TG-PPO        clipped (eps=0.2)   ratio-weighted GAE, lambda = 0.95           regressed on target
TG-AC         unclipped           lambda = 0: ``A_t = rho_t delta_t``          TD(0) target under p~
TG-PG         unclipped           ``monte_carlo=True``: ``A_t = G_t - V(s_t)``   optional, baseline only
============  ==================  ==========================================  ======================

"Unclipped" (``clip_epsilon=None``) is the importance-sampled policy-gradient surrogate
``-w A pi/pi_old``, whose gradient at the collecting policy is ``-w A grad log pi``, i.e. the actor
updates of Algorithms 1 and 2 (use one optimiser step per batch to be exactly on-policy).

**Agent.** The advantage is the ratio-weighted GAE ``A_t`` (its expectation under the nominal data is
the GAE under p~; see :mod:`torchrl_tg.objectives.functional`), multiplied by the state weight
``w_t`` (``~ d^{pi,p~}(s_t) / d^{pi,p}(s_t)``, Eq. 3.10; 1 unless ``state_correction`` is on); the
critic is regressed on the ratio-weighted value target (Eq. 3.12 by importance sampling), without
the state weight. With the adversary at the nominal kernel (all ratios 1) the agent part is exactly
:class:`~torchrl.objectives.ClipPPOLoss` with GAE.

**Adversary** (``loss_adversary``, minimised by the adversary, which thereby *lowers* the agent's
return): the transition gradient of Theorem 3 with the ratios of Theorem 4,

.. math::

    \\nabla_\\theta \\mathcal L_{adv} = \\operatorname{mean}_t\\Big[
      \\operatorname{sg}(w_t \\rho_t \\psi_t)\\, \\nabla_\\theta \\log \\tilde p_\\theta(\\xi_t \\mid s_t, a_t)
      + \\beta\\, \\operatorname{sg}(w_t)\\, \\nabla_\\theta \\mathrm{KL}\\big(\\tilde p_\\theta(\\cdot\\mid s_t,a_t)
      \\,\\|\\, p(\\cdot\\mid s_t,a_t)\\big)\\Big],

where ``psi_t = delta_t + gamma lambda (1 - done_t) A_{t+1}`` is a lambda-return target for the
transition ``s_t, a_t -> s_{t+1}`` under p~ minus the baseline ``V(s_t)`` (``psi_t = delta_t`` for
TG-AC, ``r_t + gamma G_{t+1} - V(s_t)`` for TG-PG). The baseline leaves it unbiased because
``E_p[rho grad log p~_theta | s, a] = sum_x grad p~_theta(x | s, a) = 0``. The KL is the closed form
per visited ``(s, a)``; its gradient treats the visitation distribution as fixed (as the thesis's
Eq. A.14 does). It is implemented by
:func:`~torchrl_tg.objectives.functional.transition_gradient_surrogate` with the *current*
``rho_theta = exp(log p~_theta - log q)`` (``q`` = the collecting kernel), so repeated adversary
steps on one batch stay correctly importance-weighted.

**Collection modes.** ``collection="nominal"`` (the thesis): data from p, ``q = p``, ratios as above.
``collection="adversarial"``: data from p~ (the env drew its noise from the adversary), so the
agent's ratios are 1 (plain GAE on the adversarial data) and the adversary uses its on-policy score
function, importance-weighted by ``p~_theta / p~_old`` with ``p~_old`` the stored
``"transition_log_prob"`` of the collecting adversary (which is 1 on the first step).

The agent's losses never backpropagate into the adversary (its outputs enter them only through the
detached advantage) and ``loss_adversary`` never into the actor or critic (everything it reads from
them is detached), so a trainer can sum every ``loss_*`` entry and step one optimiser per player
(:meth:`TGPPOLoss.agent_parameters`, :meth:`TGPPOLoss.adversary_parameters`).

Thesis discrepancies, resolved by the derivation above: Algorithm 1 multiplies its already
ratio-weighted return ``G_t`` (which contains ``rho_t``) by ``rho_t`` once more, here the weight is
``rho_t psi_t = G_t`` (one ``rho_t``); Algorithm 2 swaps the ``beta`` between its KL and score terms,
here ``beta`` weighs the KL; Algorithm 2's critic uses the unweighted ``delta_t``, here it is the
ratio-weighted target so the critic estimates ``V_{pi,p~}`` as Eq. 3.12 asks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.objectives import ClipPPOLoss, PPOLoss
from torchrl.objectives.utils import dispatch_value_estimator

from torchrl_tg._kwargs import strict_kwargs
from torchrl_tg.modules.adversary import TransitionAdversary
from torchrl_tg.objectives.functional import effective_sample_size, transition_gradient_surrogate
from torchrl_tg.objectives.value import RATIO_WEIGHTED_GAE, RatioWeightedGAE

__all__ = ["TGACLoss", "TGPGLoss", "TGPPOLoss"]

Collection = Literal["nominal", "adversarial"]

_ESTIMATOR_HINTS = {
    name: (
        f"{name} belongs to the value estimator: "
        f"loss.make_value_estimator({name}=...) (see RatioWeightedGAE)."
    )
    for name in (
        "gamma", "lmbda", "ratio_clip", "state_correction", "state_ratio_clip", "monte_carlo",
        "average_gae",
    )
}

_NO_TIME_DIM = (
    "{cls}: {key!r} is missing and the data have no time dimension (batch_size {shape}, dim names "
    "{names}), so the ratio-weighted value estimator cannot run here: on a flat or shuffled "
    "minibatch it would chain transition ratios across unrelated steps. Compute the advantage once "
    "per collected batch, before flattening it:\n"
    "  - hand-written loop: call loss.value_estimator(batch) on the [env, time] batch, then "
    "flatten and minibatch;\n"
    "  - TorchRL trainer (torchrl.trainers.algorithms.PPOTrainer): build it with "
    "torchrl_tg.adapters.torchrl_trainers.make_tg_ppo_trainer, or with add_gae=False and "
    "torchrl_tg.adapters.torchrl_trainers.TGValueEstimatorHook(loss) registered, which runs it once per "
    "collected batch (not gae=loss.value_estimator: PPOTrainer runs that once per epoch, on ratios and "
    "values that moved since the batch was collected; docs/compose.md);\n"
    "  - TorchRL config system: bind the RatioWeightedGAE node to the loss's own modules "
    "(RatioWeightedGAE.for_loss(loss) / loss.value_estimator), not to copies of the critic and "
    "adversary.\n"
    "A 1-D batch that is one trajectory can be marked with batch.refine_names('time')."
)


def _dim_names(tensordict: TensorDictBase):
    try:
        return list(tensordict.names)
    except Exception:  # noqa: BLE001 - some lazy tensordicts have no names
        return None


def _has_time_dim(tensordict: TensorDictBase) -> bool:
    """At least two batch dims, or one named ``"time"`` (TorchRL collectors name it so)."""
    if tensordict.batch_dims >= 2:
        return True
    names = _dim_names(tensordict)
    return tensordict.batch_dims == 1 and names is not None and names[-1] == "time"


def _check_beta(beta) -> torch.dtype:
    """Validates ``beta`` (a finite scalar >= 0) and returns the dtype of its buffer."""
    if isinstance(beta, torch.Tensor):
        if beta.numel() != 1:
            raise ValueError(f"beta must be a scalar, got a tensor of shape {tuple(beta.shape)}.")
        dtype = beta.dtype if beta.is_floating_point() else torch.get_default_dtype()
        value = float(beta)
    elif isinstance(beta, (int, float)) and not isinstance(beta, bool):
        dtype, value = torch.get_default_dtype(), float(beta)
    else:
        raise ValueError(f"beta must be a float or a scalar tensor, got {beta!r}.")
    if not value >= 0 or value == float("inf"):
        raise ValueError(f"beta must be finite and >= 0, got {value}.")
    return dtype


class TGPPOLoss(ClipPPOLoss):
    """PPO with the transition gradient and transition adjustment sampling (thesis Algorithm 3).

    See the module docstring for the objectives. Keyword arguments not listed are forwarded to
    :class:`~torchrl.objectives.ClipPPOLoss` (``clip_value``, ``separate_losses``, ``reduction``,
    ``samples_mc_entropy``, ...); any other name raises ``TypeError`` listing the accepted ones
    (``gamma``/``lmbda`` belong to :meth:`make_value_estimator`).

    Args:
        actor_network (ProbabilisticTensorDictSequential): the policy, writing
            ``"action_log_prob"`` at collection time.
        critic_network (TensorDictModule, optional): the critic writing ``"state_value"``
            (optional only for :class:`TGPGLoss`).
        adversary_network (TensorDictModule, optional): the
            :class:`~torchrl_tg.modules.TransitionAdversary`, reading ``"observation"``,
            ``"action"``, ``("next", "transition_noise")`` and writing ``"transition_log_prob"``,
            ``"log_transition_ratio"``, ``"transition_kl"`` (``[*B, 1]``, ``docs/CONTRACTS.md``).
            ``None`` gives the nominal baseline (PPO / AC / PG) through the same code path, with
            no ``loss_adversary``.

    Keyword Args:
        clip_epsilon (float, optional): PPO clip. ``None``: unclipped importance-sampled policy
            gradient. Defaults to ``0.2``.
        entropy_bonus (bool): add ``loss_entropy``. Defaults to ``True``.
        entropy_coeff (float): entropy weight. Defaults to ``0.0``.
        critic_coeff (float): critic weight. Defaults to ``0.5``.
        loss_critic_type (str): ``"l2"``, ``"l1"`` or ``"smooth_l1"``. Defaults to ``"l2"``.
        normalize_advantage (bool): standardise the (state-weighted) advantage per minibatch.
            Defaults to ``True``.
        beta (float or Tensor): KL weight of the adversary. Defaults to ``1.0``, the weight of
            Objective 2 (Eq. 3.5). Stored as the floating-point scalar buffer ``loss.beta``
            (``float32``, or the given tensor's float dtype) and read at every call, by this loss
            and by the fused update built from it
            (:meth:`~torchrl_tg.objectives.fused.FusedPPOObjective.from_loss`), so a schedule
            reaches both: ``loss.beta = 0.5`` (TorchRL's schedulable-buffer assignment, in place),
            ``loss.beta.copy_(t)`` / ``loss.beta.mul_(k)`` (e.g. a dual-ascent controller on
            ``log beta``), or a TorchRL parameter scheduler on ``"beta"``.
        collection (str): ``"nominal"`` or ``"adversarial"``, see the module docstring. Defaults to
            ``"nominal"``.

    The value estimator (default :class:`~torchrl_tg.objectives.RatioWeightedGAE`, ``gamma=0.99``,
    ``lmbda=0.95``) is configured with :meth:`make_value_estimator`; run it on the whole batch
    ``[*B, T]`` before minibatching: ``loss.value_estimator(batch)`` in a hand-written loop,
    :func:`~torchrl_tg.adapters.torchrl_trainers.make_tg_ppo_trainer` for TorchRL's ``PPOTrainer``
    (``add_gae=False`` and ``TGValueEstimatorHook(loss)``: once per collected batch; TorchRL's own
    ``gae=`` hook would run it once per epoch, docs/compose.md). If ``"advantage"`` is missing at
    ``forward`` it is run there, but only on data that still has its time dimension (at least two
    batch dims, or a 1-D batch whose dim is named ``"time"``, as collectors name it): on a flat or
    shuffled minibatch the ratios would chain across unrelated steps, so that raises
    ``ValueError`` naming the fix.

    Keys: the tensordict keys (``loss.tensor_keys``, see :class:`TGPPOLoss._AcceptedKeys`) are
    shared with the value estimator and with a :class:`~torchrl_tg.modules.TransitionAdversary`:
    the loss adopts the adversary's keys at construction and ``loss.set_keys(...)`` renames them in
    the adversary too (for another adversary module, the keys are checked against its
    ``out_keys``).

    Outputs: ``loss_objective``, ``loss_critic``, ``loss_entropy`` (if enabled), ``loss_adversary``
    (if an adversary is given), and detached diagnostics: ``entropy``, ``kl_approx``,
    ``clip_fraction``, ``ESS``/``mean_ratio``/``max_ratio`` (of the *policy* ratio, as in
    ClipPPOLoss), and for the *transition* ratio ``ratio_mean``, ``ratio_max`` (current
    ``p~_theta / p`` on the batch), ``ess`` (normalised effective sample size of the cumulative
    weights ``prod_{i=start}^{t} rho_i`` the agent's estimate used, in ``(0, 1]``), ``kl`` (mean
    closed-form KL).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import NormalParamExtractor, ProbabilisticTensorDictModule as Prob
        >>> from tensordict.nn import ProbabilisticTensorDictSequential as Seq, TensorDictModule as Mod
        >>> from torchrl.modules import TanhNormal
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> actor = Seq(
        ...     Mod(torch.nn.Sequential(torch.nn.Linear(3, 4), NormalParamExtractor()),
        ...         ["observation"], ["loc", "scale"]),
        ...     Prob(["loc", "scale"], ["action"], distribution_class=TanhNormal, return_log_prob=True),
        ... )
        >>> critic = Mod(torch.nn.Linear(3, 1), ["observation"], ["state_value"])
        >>> class Adversary(torch.nn.Module):  # a categorical over 3 noise cells, nominal (1/3 each)
        ...     def __init__(self):
        ...         super().__init__()
        ...         self.logits = torch.nn.Linear(5, 3)
        ...     def forward(self, obs, action, noise):
        ...         logp = self.logits(torch.cat([obs, action], -1)).log_softmax(-1)
        ...         lp = logp.gather(-1, noise.long())
        ...         nominal = torch.full_like(logp, 1 / 3).log()
        ...         kl = (logp.exp() * (logp - nominal)).sum(-1, keepdim=True)
        ...         return lp, lp - nominal[..., :1], kl
        >>> adversary = Mod(Adversary(), ["observation", "action", ("next", "transition_noise")],
        ...                 ["transition_log_prob", "log_transition_ratio", "transition_kl"])
        >>> loss = TGPPOLoss(actor, critic, adversary, beta=0.1)
        >>> _ = loss.make_value_estimator(gamma=0.99, lmbda=0.95)
        >>> B, T = 2, 8
        >>> data = TensorDict({"observation": torch.randn(B, T, 3)}, [B, T])
        >>> with torch.no_grad():
        ...     data = actor(data)
        >>> data["next"] = TensorDict({
        ...     "observation": torch.randn(B, T, 3), "reward": torch.randn(B, T, 1),
        ...     "done": torch.zeros(B, T, 1, dtype=torch.bool),
        ...     "terminated": torch.zeros(B, T, 1, dtype=torch.bool),
        ...     "transition_noise": torch.randint(3, (B, T, 1))}, [B, T])
        >>> _ = loss.value_estimator(data)  # once per batch, with the current adversary
        >>> out = loss(data.reshape(-1))
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_adversary', 'loss_critic', 'loss_entropy', 'loss_objective']
        >>> float(out["ratio_mean"]) > 0 and 0 < float(out["ess"]) <= 1
        True
    """

    @dataclass
    class _AcceptedKeys(ClipPPOLoss._AcceptedKeys):
        """Tensordict keys of the TG losses: ClipPPOLoss's plus the transition-gradient ones.

        Attributes:
            log_transition_ratio (NestedKey): ``log rho_t`` (adversary output).
                Defaults to ``"log_transition_ratio"``.
            transition_log_prob (NestedKey): ``log p~_theta(xi_t|s_t,a_t)`` (adversary output; the
                stored value is the collecting adversary's in adversarial mode).
                Defaults to ``"transition_log_prob"``.
            transition_kl (NestedKey): closed-form KL (adversary output). Defaults to ``"transition_kl"``.
            state_weight (NestedKey): state-distribution weight (estimator output).
                Defaults to ``"state_weight"``.
            transition_advantage (NestedKey): ``psi_t`` (estimator output).
                Defaults to ``"transition_advantage"``.
            log_cumulative_ratio (NestedKey): ``sum_{i=start}^{t} log rho_i`` (estimator output).
                Defaults to ``"log_cumulative_transition_ratio"``.
            transition_noise (NestedKey): the realised noise ``xi_t`` (adversary input, written by
                ``NoisyVelocity``). Defaults to ``("next", "transition_noise")``.
        """

        # each name under its producer's default: the adversary's outputs and input, the estimator's outputs
        log_transition_ratio: NestedKey = TransitionAdversary._AcceptedKeys.log_ratio
        transition_log_prob: NestedKey = TransitionAdversary._AcceptedKeys.log_prob
        transition_kl: NestedKey = TransitionAdversary._AcceptedKeys.kl
        state_weight: NestedKey = RatioWeightedGAE._AcceptedKeys.state_weight
        transition_advantage: NestedKey = RatioWeightedGAE._AcceptedKeys.transition_advantage
        log_cumulative_ratio: NestedKey = RatioWeightedGAE._AcceptedKeys.log_cumulative_ratio
        transition_noise: NestedKey = TransitionAdversary._AcceptedKeys.noise

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = RATIO_WEIGHTED_GAE
    SUPPORTED_VALUE_ESTIMATORS = (*ClipPPOLoss.SUPPORTED_VALUE_ESTIMATORS, RATIO_WEIGHTED_GAE)
    _schedulable_buffers = ClipPPOLoss._schedulable_buffers | {"beta"}
    _TG_ESTIMATOR_KEYS = (
        "log_transition_ratio",
        "transition_log_prob",
        "state_weight",
        "transition_advantage",
        "log_cumulative_ratio",
    )
    # loss key -> TransitionAdversary key (the adversary writes / reads these)
    _ADVERSARY_KEYS = (
        ("transition_log_prob", "log_prob"),
        ("log_transition_ratio", "log_ratio"),
        ("transition_kl", "kl"),
        ("transition_noise", "noise"),
    )
    # per-class defaults of the value estimator (TG-AC: lambda = 0, TG-PG: Monte-Carlo)
    _default_estimator_kwargs: dict = {}

    adversary_network: TensorDictModule | None

    @strict_kwargs(ClipPPOLoss.__init__, PPOLoss.__init__, hints=_ESTIMATOR_HINTS)
    def __init__(
        self,
        actor_network: TensorDictModule,
        critic_network: TensorDictModule | None = None,
        adversary_network: TensorDictModule | None = None,
        *,
        clip_epsilon: float | None = 0.2,
        entropy_bonus: bool = True,
        entropy_coeff: float = 0.0,
        critic_coeff: float | None = 0.5,
        loss_critic_type: str = "l2",
        normalize_advantage: bool = True,
        beta: float | torch.Tensor = 1.0,
        collection: Collection = "nominal",
        adversary_clip_epsilon: float | None = None,
        **kwargs,
    ):
        if collection not in ("nominal", "adversarial"):
            raise ValueError(f"collection must be 'nominal' or 'adversarial', got {collection!r}.")
        if adversary_clip_epsilon is not None and not (
            isinstance(adversary_clip_epsilon, (int, float)) and 0 < adversary_clip_epsilon < 1
        ):
            raise ValueError(f"adversary_clip_epsilon must be in (0, 1) or None, got {adversary_clip_epsilon!r}.")
        beta_dtype = _check_beta(beta)
        if isinstance(beta, torch.Tensor):  # the buffer is the loss's own, not the caller's tensor
            beta = beta.detach().clone()
        if (
            clip_epsilon is not None
            and not isinstance(clip_epsilon, (tuple, list))
            and clip_epsilon <= 0
        ):
            raise ValueError(f"clip_epsilon must be > 0 or None, got {clip_epsilon}.")
        if critic_network is None:
            critic_coeff = None
        self._unclipped = clip_epsilon is None
        super().__init__(
            actor_network,
            critic_network,
            clip_epsilon=0.2 if clip_epsilon is None else clip_epsilon,
            entropy_bonus=entropy_bonus,
            entropy_coeff=entropy_coeff,
            critic_coeff=critic_coeff,
            loss_critic_type=loss_critic_type,
            normalize_advantage=normalize_advantage,
            **kwargs,
        )
        self.adversary_network = adversary_network
        self.collection = collection
        self.adversary_clip_epsilon = adversary_clip_epsilon
        self.register_coeff_buffer("beta", beta, device=self._buffer_device(), dtype=beta_dtype)
        if adversary_network is not None:
            adversary_keys = getattr(adversary_network, "tensor_keys", None)
            if adversary_keys is not None and hasattr(adversary_network, "set_keys"):
                # a TransitionAdversary: its keys are the loss's (renaming either renames both)
                self.set_keys(
                    **{mine: getattr(adversary_keys, theirs) for mine, theirs in self._ADVERSARY_KEYS}
                )
            else:
                self._check_adversary_keys()

    def _buffer_device(self):
        return self.entropy_coeff.device

    # -- parameters ----------------------------------------------------------------------------

    def adversary_parameters(self) -> list[torch.nn.Parameter]:
        """The adversary's parameters (for its own optimiser)."""
        if self.adversary_network is None:
            return []
        return list(self.adversary_network.parameters())

    def agent_parameters(self) -> list[torch.nn.Parameter]:
        """The actor's and critic's parameters (for the agent's optimiser)."""
        adversary = {id(p) for p in self.adversary_parameters()}
        return [p for p in self.parameters() if id(p) not in adversary]

    # -- keys and value estimator --------------------------------------------------------------

    @property
    def out_keys(self):
        if self._out_keys is None:
            keys = list(super().out_keys)
            if self.adversary_network is not None:
                keys.extend(["loss_adversary", "ratio_mean", "ratio_max", "ess", "kl"])
            self._out_keys = keys
        return self._out_keys

    @out_keys.setter
    def out_keys(self, values):
        self._out_keys = values

    def _set_in_keys(self):
        super()._set_in_keys()
        keys = list(self._in_keys)
        if self.adversary_network is not None:
            keys.extend(k for k in self.adversary_network.in_keys if k not in keys)
        self._in_keys = keys

    def _tg_tensor_keys(self) -> dict:
        return {name: getattr(self.tensor_keys, name) for name in self._TG_ESTIMATOR_KEYS}

    def set_keys(self, **kwargs) -> None:
        """Sets tensordict key names (fields of :class:`TGPPOLoss._AcceptedKeys`).

        The new names reach the value estimator and the adversary: a
        :class:`~torchrl_tg.modules.TransitionAdversary` is renamed too
        (``transition_log_prob``, ``log_transition_ratio``, ``transition_kl``, ``transition_noise``);
        for any other adversary module the loss's keys must be among its ``out_keys``
        (``KeyError`` otherwise). Unknown names raise ``ValueError``.

        Examples:
            >>> import torch
            >>> from tensordict.nn import ProbabilisticTensorDictModule as Prob
            >>> from tensordict.nn import ProbabilisticTensorDictSequential as Seq, TensorDictModule as Mod
            >>> from torchrl_tg.modules import make_transition_adversary
            >>> actor = Seq(Mod(torch.nn.Linear(3, 2), ["observation"], ["logits"]),
            ...             Prob(["logits"], ["action"], distribution_class=torch.distributions.Categorical,
            ...                  return_log_prob=True))
            >>> adversary = make_transition_adversary(3, 2, velocity_dim=1, std=0.1)
            >>> loss = TGPPOLoss(actor, Mod(torch.nn.Linear(3, 1), ["observation"], ["state_value"]),
            ...                  adversary)
            >>> loss.set_keys(log_transition_ratio="log_rho", transition_noise="xi")
            >>> adversary.tensor_keys.log_ratio, adversary.in_keys[-1]
            ('log_rho', 'xi')
            >>> loss.value_estimator.tensor_keys.log_transition_ratio
            'log_rho'
        """
        super().set_keys(**kwargs)
        adversary = getattr(self, "adversary_network", None)
        if adversary is None:
            return
        if hasattr(adversary, "set_keys") and hasattr(adversary, "tensor_keys"):
            renamed = {
                theirs: getattr(self.tensor_keys, mine)
                for mine, theirs in self._ADVERSARY_KEYS
                if mine in kwargs
            }
            if renamed:
                adversary.set_keys(**renamed)
        else:
            self._check_adversary_keys()
        self._set_in_keys()  # the adversary's inputs may have changed

    def _check_adversary_keys(self) -> None:
        out_keys = list(getattr(self.adversary_network, "out_keys", None) or [])
        if not out_keys:
            return
        for mine, _ in self._ADVERSARY_KEYS[:3]:
            key = getattr(self.tensor_keys, mine)
            if key not in out_keys:
                raise KeyError(
                    f"{type(self).__name__} reads {mine}={key!r} from the adversary, but its out_keys "
                    f"are {out_keys}: rename the adversary's out_keys or call "
                    f"loss.set_keys({mine}=<the adversary's key>)."
                )

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        super()._forward_value_estimator_keys(**kwargs)
        estimator = getattr(self, "_value_estimator", None)
        if isinstance(estimator, RatioWeightedGAE):
            estimator.set_keys(**self._tg_tensor_keys())

    def make_value_estimator(self, value_type=None, **hyperparams):
        """Builds the value estimator: :data:`RATIO_WEIGHTED_GAE` (default) or a TorchRL one.

        Args:
            value_type: ``"ratio_weighted_gae"`` / :class:`RatioWeightedGAE` (default), a
                :class:`~torchrl.objectives.utils.ValueEstimators` member (plain TorchRL estimators
                ignore the ratios), or an estimator instance.
            **hyperparams: ``gamma``, ``lmbda``, ``ratio_clip``, ``state_correction``,
                ``state_ratio_clip``, ... The loss's adversary and collection mode are passed
                to :class:`RatioWeightedGAE` automatically.

        Returns:
            self
        """
        if value_type is None:
            value_type = self.default_value_estimator
        if value_type is RatioWeightedGAE:
            value_type = RATIO_WEIGHTED_GAE
        if value_type == RATIO_WEIGHTED_GAE:
            hyperparams = {**self._default_estimator_kwargs, **hyperparams}
        value_type, hp = self._prepare_value_estimator_kwargs(value_type, **hyperparams)
        if value_type is None:  # an estimator instance or class was given
            return self
        tensor_keys = {
            "advantage": self.tensor_keys.advantage,
            "value": self.tensor_keys.value,
            "value_target": self.tensor_keys.value_target,
            "reward": self.tensor_keys.reward,
            "done": self.tensor_keys.done,
            "terminated": self.tensor_keys.terminated,
            "sample_log_prob": self.tensor_keys.sample_log_prob,
        }
        if value_type == RATIO_WEIGHTED_GAE:
            tensor_keys.update(self._tg_tensor_keys())
        dispatch_value_estimator(
            self,
            value_type,
            supported=self.SUPPORTED_VALUE_ESTIMATORS,
            tensor_keys=tensor_keys,
            **hp,
        )
        return self

    def _ensure_advantage(self, tensordict: TensorDictBase) -> None:
        if tensordict.get(self.tensor_keys.advantage, None) is not None:
            return
        if not _has_time_dim(tensordict):
            raise ValueError(
                _NO_TIME_DIM.format(
                    cls=type(self).__name__,
                    key=self.tensor_keys.advantage,
                    shape=list(tensordict.batch_size),
                    names=_dim_names(tensordict),
                )
            )
        if self.critic_network is not None:
            params = self._cached_critic_network_params_detached
            target_params = self.target_critic_network_params
        else:
            params = target_params = None
        self.value_estimator(tensordict, params=params, target_params=target_params)

    # -- losses --------------------------------------------------------------------------------

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Computes the agent's and the adversary's losses on a (mini)batch.

        Args:
            tensordict (TensorDictBase): data with the value estimator's outputs (if
                ``"advantage"`` is missing, the estimator is run on ``tensordict``, which must
                then keep its time dimension).

        Returns:
            TensorDict with the ``loss_*`` entries and detached diagnostics.
        """
        tensordict = tensordict.clone(False)
        self._ensure_advantage(tensordict)
        agent_td = tensordict.clone(False)
        state_weight = tensordict.get(self.tensor_keys.state_weight, None)
        if state_weight is not None:  # the estimator writes ones in adversarial mode
            advantage = tensordict.get(self.tensor_keys.advantage)
            agent_td.set(self.tensor_keys.advantage, advantage * state_weight.detach())
        if self._unclipped:
            td_out = PPOLoss.forward(self, agent_td)
            td_out.set("clip_fraction", torch.zeros((), device=td_out["loss_objective"].device))
        else:
            td_out = ClipPPOLoss.forward(self, agent_td)
        if self.adversary_network is not None:
            td_out.update(self.loss_adversary(tensordict))
        return td_out

    def loss_adversary(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The adversary's loss alone: transition-gradient surrogate plus ``beta`` KL.

        Args:
            tensordict (TensorDictBase): data carrying ``"transition_advantage"`` (and
                ``"state_weight"``) from :class:`RatioWeightedGAE`; in adversarial mode also the
                collecting adversary's ``"transition_log_prob"``.

        Returns:
            TensorDict with ``loss_adversary`` and the diagnostics ``ratio_mean``,
            ``ratio_max``, ``ess``, ``kl``.
        """
        if self.adversary_network is None:
            raise RuntimeError("loss_adversary needs an adversary_network.")
        keys = self.tensor_keys
        psi = tensordict.get(keys.transition_advantage, None)
        if psi is None:
            tensordict = tensordict.clone(False)
            self._ensure_advantage(tensordict)
            psi = tensordict.get(keys.transition_advantage, None)
            if psi is None:
                raise KeyError(
                    f"{keys.transition_advantage!r} is missing: the adversary's loss needs the outputs "
                    "of the loss's own RatioWeightedGAE estimator, run once per collected batch "
                    "(with its time dimension) before minibatching. Hand-written loop: call "
                    "loss.value_estimator(batch) on the [env, time] batch. TorchRL trainer "
                    "(torchrl.trainers.algorithms.PPOTrainer): build it with "
                    "torchrl_tg.adapters.torchrl_trainers.make_tg_ppo_trainer, or add_gae=False with "
                    "TGValueEstimatorHook(loss), once per collected batch (not gae=loss.value_estimator, "
                    "which PPOTrainer runs once per epoch on stale ratios; a plain GAE writes 'advantage' "
                    "but not this key). If the estimator is not "
                    "ratio-weighted, call loss.make_value_estimator('ratio_weighted_gae') first."
                )
        adversary = self.adversary_network
        out = adversary(tensordict.select(*adversary.in_keys, strict=False))
        log_prob = out.get(keys.transition_log_prob)
        log_ratio = out.get(keys.log_transition_ratio)
        kl = out.get(keys.transition_kl)
        weight = tensordict.get(keys.state_weight, None)
        done = tensordict.get(("next", keys.done), None)
        if done is not None:  # done steps carry no noise (docs/CONTRACTS.md): no score, no KL
            weight = self.adversary_weight(weight, done, log_prob)
        def stored_log_prob(needed_by: str) -> torch.Tensor:
            """The batch's ``transition_log_prob``: the adversary's when the batch was prepared."""
            stored = tensordict.get(keys.transition_log_prob, None)
            if stored is None:
                raise KeyError(
                    f"{needed_by} needs the batch's {keys.transition_log_prob!r} (the adversary's log-prob "
                    "when the batch was collected or prepared; the value estimator writes it)."
                )
            return stored

        if self.collection == "nominal":
            behavior_log_prob = (log_prob - log_ratio).detach()  # log p
        else:  # the collecting adversary's
            behavior_log_prob = stored_log_prob("collection='adversarial'")
        psi = psi.view_as(log_prob)
        if weight is not None:
            weight = weight.view_as(log_prob)
        anchor = None
        if self.adversary_clip_epsilon is not None:  # the clip's anchor
            anchor = stored_log_prob("adversary_clip_epsilon").view_as(log_prob)
        per_sample = self.adversary_surrogate(log_prob, behavior_log_prob, psi, weight, kl, anchor)
        td_out = TensorDict(
            {"loss_adversary": self._reduce_loss(per_sample, tensordict).squeeze(-1)}
        )
        with torch.no_grad():
            ratio = log_ratio.detach().exp()
            td_out.set("ratio_mean", ratio.mean())
            td_out.set("ratio_max", ratio.max())
            log_w = tensordict.get(keys.log_cumulative_ratio, None)
            if log_w is None:
                log_w = (
                    torch.zeros_like(log_ratio) if self.collection == "adversarial" else log_ratio
                )
            td_out.set("ess", effective_sample_size(log_w))
            td_out.set("kl", kl.detach().mean())
        return td_out

    # -- the adversary's objective on tensors (shared with the fused update) --------------------

    @staticmethod
    def adversary_weight(
        state_weight: torch.Tensor | None, done: torch.Tensor, like: torch.Tensor
    ) -> torch.Tensor:
        """Per-sample weight of the adversary's terms: ``state_weight * (1 - done)``, shaped ``like``.

        Done steps carry no noise (``docs/CONTRACTS.md``), so they get no score term and no KL.
        """
        valid = (~done).to(like.dtype).view_as(like)
        return valid if state_weight is None else state_weight.view_as(like) * valid

    def adversary_surrogate(
        self,
        log_prob: torch.Tensor,
        behavior_log_prob: torch.Tensor,
        transition_advantage: torch.Tensor,
        weight: torch.Tensor | None,
        transition_kl: torch.Tensor,
        anchor_log_prob: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Per-sample transition-gradient surrogate with this loss's ``beta`` (read at the call).

        :func:`~torchrl_tg.objectives.functional.transition_gradient_surrogate` weighted by the
        buffer ``self.beta``, clipped with ``adversary_clip_epsilon`` around ``anchor_log_prob``
        (the adversary when the batch was prepared); :meth:`loss_adversary` and the fused update
        both call it, so the adversary's objective is wired in one place. ``log_prob -
        behavior_log_prob`` is the log-ratio of the current adversary to the collecting kernel
        (only differences matter).
        """
        return transition_gradient_surrogate(
            log_prob,
            behavior_log_prob,
            transition_advantage,
            weight,
            transition_kl=transition_kl,
            beta=self.beta,
            clip_epsilon=self.adversary_clip_epsilon,
            anchor_log_prob=anchor_log_prob,
        )


class _UnclippedTGLoss(TGPPOLoss):
    """:class:`TGPPOLoss` with the defaults of the thesis's on-policy Algorithms 1-2.

    ``clip_epsilon=None`` (the unclipped importance-sampled surrogate) and no advantage
    normalisation; subclasses set the value estimator's defaults.
    """

    def __init__(
        self,
        actor_network,
        critic_network=None,
        adversary_network=None,
        *,
        clip_epsilon: float | None = None,
        normalize_advantage: bool = False,
        **kwargs,
    ):
        super().__init__(
            actor_network,
            critic_network,
            adversary_network,
            clip_epsilon=clip_epsilon,
            normalize_advantage=normalize_advantage,
            **kwargs,
        )


class TGACLoss(_UnclippedTGLoss):
    """TG-AC (thesis Algorithm 2): :class:`TGPPOLoss` configured as a one-step actor-critic.

    Defaults: ``clip_epsilon=None`` (unclipped ``-rho_t delta_t log pi`` surrogate), no advantage
    normalisation, value estimator :class:`RatioWeightedGAE` with ``lmbda=0``, so
    ``A_t = rho_t delta_t``, the adversary's ``psi_t = delta_t`` and the critic's target is
    ``V(s_t) + rho_t delta_t`` (TD(0) under p~). Everything else as in :class:`TGPPOLoss`.

    Examples:
        >>> import torch
        >>> from tensordict.nn import ProbabilisticTensorDictModule as Prob
        >>> from tensordict.nn import ProbabilisticTensorDictSequential as Seq, TensorDictModule as Mod
        >>> actor = Seq(Mod(torch.nn.Linear(3, 2), ["observation"], ["logits"]),
        ...             Prob(["logits"], ["action"], distribution_class=torch.distributions.Categorical,
        ...                  return_log_prob=True))
        >>> critic = Mod(torch.nn.Linear(3, 1), ["observation"], ["state_value"])
        >>> loss = TGACLoss(actor, critic)
        >>> _ = loss.make_value_estimator(gamma=0.9)
        >>> float(loss.value_estimator.lmbda)
        0.0
    """

    _default_estimator_kwargs = {"lmbda": 0.0}


class TGPGLoss(_UnclippedTGLoss):
    """TG-PG (thesis Algorithm 1): REINFORCE with cumulative-ratio-weighted returns.

    :class:`TGPPOLoss` configured with ``clip_epsilon=None``, no advantage normalisation and the
    value estimator :class:`RatioWeightedGAE` with ``monte_carlo=True``:
    ``G_t = sum_{t'>=t} gamma^{t'-t} W_{t,t'} r_{t'}`` (Eq. 3.11, nothing bootstrapped, so episodes
    should end inside the batch), ``A_t = G_t - V(s_t)`` and ``psi_t = r_t + gamma G_{t+1} - V(s_t)``.
    The critic is optional and only a baseline (regressed on ``G_t``); without it ``V = 0``.

    Examples:
        >>> import torch
        >>> from tensordict.nn import ProbabilisticTensorDictModule as Prob
        >>> from tensordict.nn import ProbabilisticTensorDictSequential as Seq, TensorDictModule as Mod
        >>> actor = Seq(Mod(torch.nn.Linear(3, 2), ["observation"], ["logits"]),
        ...             Prob(["logits"], ["action"], distribution_class=torch.distributions.Categorical,
        ...                  return_log_prob=True))
        >>> loss = TGPGLoss(actor)  # no critic, no adversary: plain REINFORCE
        >>> _ = loss.make_value_estimator(gamma=0.9)
        >>> loss.value_estimator.monte_carlo
        True
    """

    _default_estimator_kwargs = {"lmbda": 1.0, "monte_carlo": True}
