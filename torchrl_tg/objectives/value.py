"""The ratio-weighted GAE value estimator (TorchRL ``ValueEstimatorBase`` / ``GAE`` subclass).

It plugs in wherever :class:`torchrl.objectives.value.GAE` does (``loss.make_value_estimator(...)``,
called once per collected batch ``[*B, T]``) and writes, next to ``"advantage"`` and
``"value_target"``, the keys the transition-gradient losses read: ``"state_weight"``,
``"transition_advantage"`` and ``"log_cumulative_transition_ratio"``. See
:mod:`torchrl_tg.objectives.functional` for the estimator.

It is registered in TorchRL's value-estimator registry under the string key
:data:`RATIO_WEIGHTED_GAE` (``"ratio_weighted_gae"``), the default of the TG losses.
"""

from __future__ import annotations

import contextlib
from dataclasses import asdict, dataclass
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.objectives.utils import register_value_estimator
from torchrl.objectives.value import GAE

from torchrl_tg._kwargs import strict_kwargs
from torchrl_tg.modules.adversary import TransitionAdversary
from torchrl_tg.objectives.functional import ratio_weighted_gae_terms

__all__ = ["RATIO_WEIGHTED_GAE", "RatioWeightedGAE"]

RATIO_WEIGHTED_GAE = "ratio_weighted_gae"
"""Registry key of :class:`RatioWeightedGAE` (``loss.make_value_estimator("ratio_weighted_gae")``)."""

Collection = Literal["nominal", "adversarial"]


@register_value_estimator(RATIO_WEIGHTED_GAE, default_kwargs={"gamma": 0.99, "lmbda": 0.95})
class RatioWeightedGAE(GAE):
    """GAE under the adversary's kernel p~ from nominal data, by transition adjustment sampling.

    Thesis ch. 3, Theorem 4 and Eq. 3.11: ``A_t = rho_t (delta_t + gamma lambda (1 - done_t) A_{t+1})``
    with ``rho_t = p~(s_{t+1}|s_t,a_t) / p(s_{t+1}|s_t,a_t)`` read from ``"log_transition_ratio"``.
    The critic is run on ``s_t`` and ``s_{t+1}`` (no gradient) as in GAE. If an
    ``adversary_network`` is given and the log-ratio key is missing, the adversary is run first
    under ``no_grad`` (it writes ``"transition_log_prob"``, ``"log_transition_ratio"``, ... into the
    tensordict). Delete the key (or pass ``rerun_adversary=True``) to refresh the ratios after the
    adversary has been updated.

    Args:
        gamma (scalar): discount factor.
        lmbda (scalar): GAE lambda (ignored when ``monte_carlo=True``).
        value_network (TensorDictModule, optional): the critic writing ``"state_value"``. If
            ``None``, ``"state_value"`` and ``("next", "state_value")`` are read from the data (or
            taken as 0 when ``monte_carlo=True``).

    Keyword Args:
        adversary_network (TensorDictModule, optional): the
            :class:`~torchrl_tg.modules.TransitionAdversary` (or any module writing the keys of
            ``docs/CONTRACTS.md``). Defaults to ``None`` (the log-ratio must be in the data, or it
            is taken as 0, i.e. plain GAE).
        collection (str): ``"nominal"`` (data from p: weight by the ratios) or ``"adversarial"``
            (data from p~: every ratio is 1 for the estimate, the adversary is only run to record
            its log-probabilities). Defaults to ``"nominal"``.
        ratio_clip (float, optional): per-step truncation ``rho -> min(rho, ratio_clip)``. Defaults
            to ``None`` (unbiased).
        state_correction (bool): write the truncated state-distribution weight
            ``min(prod_{i<t} rho_i, state_ratio_clip)`` (Eq. 3.8-3.10) to ``"state_weight"``;
            otherwise ones are written. Defaults to ``False``.
        state_ratio_clip (float, optional): cap of the state weight. Defaults to ``2.0``.
        monte_carlo (bool): TG-PG mode (Algorithm 1): ``value_target`` is the ratio-weighted
            Monte-Carlo return ``G_t`` of Eq. 3.11 (nothing bootstrapped), ``advantage = G_t - V(s_t)``
            and ``transition_advantage = r_t + gamma (1 - done_t) G_{t+1} - V(s_t)``; the critic, if
            any, is only a baseline. Defaults to ``False``.
        rerun_adversary (bool): run the adversary even if the log-ratio key is present. Defaults
            to ``False``.
        average_gae (bool): standardise the advantage. Defaults to ``False``.
        differentiable (bool): let gradients flow into the critic's ``V(s_t)``. Defaults to ``False``.
        **kwargs: forwarded to :class:`~torchrl.objectives.value.GAE` (``device``, ``time_dim``,
            ``skip_existing``, ...); any other name raises ``TypeError`` listing the accepted ones.

    Keys read: ``"state_value"`` (via the critic), ``("next", "reward")``, ``("next", "done")``,
    ``("next", "terminated")``, ``"log_transition_ratio"``. Keys written: ``"advantage"``,
    ``"value_target"``, ``"state_weight"``, ``"transition_advantage"``,
    ``"log_cumulative_transition_ratio"`` (all ``[*B, T, 1]``, no gradient), plus the critic's and
    the adversary's outputs.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> critic = TensorDictModule(torch.nn.Linear(3, 1), ["observation"], ["state_value"])
        >>> est = RatioWeightedGAE(gamma=0.99, lmbda=0.95, value_network=critic)
        >>> B, T = 2, 5
        >>> td = TensorDict({
        ...     "observation": torch.randn(B, T, 3),
        ...     "log_transition_ratio": torch.zeros(B, T, 1),
        ...     "next": {"observation": torch.randn(B, T, 3), "reward": torch.randn(B, T, 1),
        ...              "done": torch.zeros(B, T, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(B, T, 1, dtype=torch.bool)},
        ... }, [B, T])
        >>> td = est(td)
        >>> sorted(k for k in td.keys() if isinstance(k, str))  # doctest: +NORMALIZE_WHITESPACE
        ['advantage', 'log_cumulative_transition_ratio', 'log_transition_ratio', 'next',
         'observation', 'state_value', 'state_weight', 'transition_advantage', 'value_target']
        >>> torch.allclose(td["advantage"], td["transition_advantage"])  # ratios are 1
        True
    """

    @dataclass
    class _AcceptedKeys(GAE._AcceptedKeys):
        """Tensordict keys of the estimator, GAE's plus the transition-gradient ones.

        Attributes:
            log_transition_ratio (NestedKey): input ``log rho_t``. Defaults to ``"log_transition_ratio"``.
            transition_log_prob (NestedKey): the adversary's ``log p~(xi_t|s_t,a_t)`` (written by the
                adversary). Defaults to ``"transition_log_prob"``.
            state_weight (NestedKey): output state weight. Defaults to ``"state_weight"``.
            transition_advantage (NestedKey): output ``psi_t``. Defaults to ``"transition_advantage"``.
            log_cumulative_ratio (NestedKey): output untruncated ``sum_{i=start}^{t} log rho_i``.
                Defaults to ``"log_cumulative_transition_ratio"``.
        """

        # the adversary's outputs under the adversary's own default names (one owner per name)
        log_transition_ratio: NestedKey = TransitionAdversary._AcceptedKeys.log_ratio
        transition_log_prob: NestedKey = TransitionAdversary._AcceptedKeys.log_prob
        state_weight: NestedKey = "state_weight"
        transition_advantage: NestedKey = "transition_advantage"
        log_cumulative_ratio: NestedKey = "log_cumulative_transition_ratio"

    default_keys = _AcceptedKeys

    @strict_kwargs(GAE.__init__)
    def __init__(
        self,
        *,
        gamma: float | torch.Tensor,
        lmbda: float | torch.Tensor,
        value_network: TensorDictModuleBase | None,
        adversary_network: TensorDictModuleBase | None = None,
        collection: Collection = "nominal",
        ratio_clip: float | None = None,
        state_correction: bool = False,
        state_ratio_clip: float | None = 2.0,
        monte_carlo: bool = False,
        rerun_adversary: bool = False,
        average_gae: bool = False,
        differentiable: bool = False,
        **kwargs,
    ):
        if collection not in ("nominal", "adversarial"):
            raise ValueError(f"collection must be 'nominal' or 'adversarial', got {collection!r}.")
        if ratio_clip is not None and ratio_clip <= 0:
            raise ValueError(f"ratio_clip must be > 0 or None, got {ratio_clip}.")
        if state_ratio_clip is not None and state_ratio_clip <= 0:
            raise ValueError(f"state_ratio_clip must be > 0 or None, got {state_ratio_clip}.")
        super().__init__(
            gamma=gamma,
            lmbda=lmbda,
            value_network=value_network,
            average_gae=average_gae,
            differentiable=differentiable,
            **kwargs,
        )
        # kept out of the module tree, like the value network: the loss owns the parameters
        self.__dict__["adversary_network"] = adversary_network
        self.collection = collection
        self.ratio_clip = ratio_clip
        self.state_correction = state_correction
        self.state_ratio_clip = state_ratio_clip
        self.monte_carlo = monte_carlo
        self.rerun_adversary = rerun_adversary

    def set_keys(self, **kwargs) -> None:
        """Sets tensordict key names; unknown names raise ``KeyError``.

        (TorchRL's version looks names up in the dataclass ``__dict__``, which misses inherited
        fields, so it is re-implemented on ``__dataclass_fields__``.)
        """
        fields = self._AcceptedKeys.__dataclass_fields__
        for name, value in kwargs.items():
            if name not in fields:
                raise KeyError(
                    f"{name} is not an accepted tensordict key for {type(self).__name__}."
                )
            if value is None:
                raise ValueError("tensordict keys cannot be None")
            if not isinstance(value, (str, tuple)):
                raise ValueError(f"key name must be a NestedKey, got {type(value)}")
            kwargs[name] = unravel_key(value)
        if "value" in kwargs and hasattr(self.value_network, "out_keys"):
            if kwargs["value"] not in self.value_network.out_keys:
                raise KeyError(
                    f"value key {kwargs['value']!r} not found in value network out_keys "
                    f"{self.value_network.out_keys}"
                )
        conf = asdict(self.default_keys() if self._tensor_keys is None else self._tensor_keys)
        conf.update(kwargs)
        self._tensor_keys = self._AcceptedKeys(**conf)

    @classmethod
    def for_loss(cls, loss_module, **hyperparams):
        """Builds the estimator for a TG loss: its critic, adversary and collection mode."""
        hyperparams.setdefault("value_network", getattr(loss_module, "critic_network", None))
        hyperparams.setdefault("adversary_network", getattr(loss_module, "adversary_network", None))
        if hasattr(loss_module, "collection"):
            hyperparams.setdefault("collection", loss_module.collection)
        return cls(**hyperparams)

    @property
    def out_keys(self):
        keys = self.tensor_keys
        return [
            keys.advantage,
            keys.value_target,
            keys.state_weight,
            keys.transition_advantage,
            keys.log_cumulative_ratio,
        ]

    def _run_adversary(self, tensordict: TensorDictBase) -> None:
        adversary = self.adversary_network
        if adversary is None:
            return
        key = self.tensor_keys.log_transition_ratio
        if not self.rerun_adversary and tensordict.get(key, None) is not None:
            return
        with torch.no_grad():
            out = adversary(tensordict.select(*adversary.in_keys, strict=False))
        for k in adversary.out_keys:
            tensordict.set(k, out.get(k).detach())

    def _values(self, tensordict, params, target_params):
        key = self.tensor_keys.value
        net = self.value_network
        if net is None:
            value = tensordict.get(key, None)
            next_value = tensordict.get(("next", key), None)
            if value is None or next_value is None:
                if not self.monte_carlo:
                    raise KeyError(
                        f"No value network was given and {key!r} / ('next', {key!r}) are missing."
                    )
                reward = tensordict.get(("next", self.tensor_keys.reward))
                value = torch.zeros_like(reward) if value is None else value
                next_value = torch.zeros_like(reward) if next_value is None else next_value
            return value, next_value.detach()

        def call(data, p):
            ctx = (
                p.to_module(net, preserve_module_state=False)
                if p is not None
                else contextlib.nullcontext()
            )
            with ctx:
                return net(data.select(*net.in_keys, strict=False)).get(key)

        if params is not None:
            params = params.detach()
        if target_params is None:
            target_params = params
        with torch.set_grad_enabled(self.differentiable and torch.is_grad_enabled()):
            value = call(tensordict, params)
        with torch.no_grad():
            next_value = call(tensordict.get("next"), target_params)
        tensordict.set(key, value)
        tensordict.set(("next", key), next_value)
        return value, next_value

    def forward(
        self,
        tensordict: TensorDictBase,
        *,
        params: TensorDictBase | None = None,
        target_params: TensorDictBase | None = None,
        time_dim: int | None = None,
    ) -> TensorDictBase:
        """Computes the ratio-weighted advantage of ``tensordict`` (shape ``[*B, T]``) in place.

        Args:
            tensordict (TensorDictBase): the collected batch, time along ``time_dim``.

        Keyword Args:
            params (TensorDictBase, optional): critic parameters (detached here).
            target_params (TensorDictBase, optional): critic parameters for ``V(s_{t+1})``.
            time_dim (int, optional): the time dimension of ``tensordict``; by default the
                estimator's ``time_dim``, the dim named ``"time"``, or the last one.

        Returns:
            the same tensordict, with the output keys written.
        """
        if tensordict.batch_dims < 1:
            raise RuntimeError(
                f"Expected a tensordict with a time dimension, got batch_size {tensordict.batch_size}."
            )
        keys = self.tensor_keys
        self._run_adversary(tensordict)
        value, next_value = self._values(tensordict, params, target_params)
        reward = tensordict.get(("next", keys.reward))
        done = tensordict.get(("next", keys.done))
        terminated = tensordict.get(("next", keys.terminated), default=done)
        log_ratio = tensordict.get(keys.log_transition_ratio, None)
        if log_ratio is None or self.collection == "adversarial":
            log_ratio = torch.zeros_like(reward)
        # NoisyVelocity applies no noise on done steps (docs/CONTRACTS.md): their ratio is 1
        # (ratio_weighted_gae_terms masks them too).
        log_ratio = log_ratio.detach().masked_fill(done, 0.0)
        gamma = self.gamma.to(reward.device)
        lmbda = self.lmbda.to(reward.device)
        steps_to_next_obs = tensordict.get(keys.steps_to_next_obs, None)
        if steps_to_next_obs is not None:
            gamma = gamma ** steps_to_next_obs.view_as(reward)
        tdim = self._get_time_dim(time_dim, tensordict)
        kwargs = dict(
            ratio_clip=self.ratio_clip,
            state_correction=self.state_correction,
            state_ratio_clip=self.state_ratio_clip,
            time_dim=tdim,
        )
        if self.monte_carlo:
            zeros = torch.zeros_like(reward)
            out = ratio_weighted_gae_terms(
                gamma, 1.0, zeros, zeros, reward, done, terminated=done, log_ratio=log_ratio, **kwargs
            )
            baseline = value.detach() if not self.differentiable else value
            advantage = out.advantage - baseline
            value_target = out.advantage
            transition_advantage = out.transition_advantage - value.detach()
        else:
            out = ratio_weighted_gae_terms(
                gamma, lmbda, value, next_value, reward, done, terminated=terminated,
                log_ratio=log_ratio, **kwargs
            )
            advantage, value_target = out.advantage, out.value_target
            transition_advantage = out.transition_advantage.detach()
        if self.average_gae:
            advantage = (advantage - advantage.mean()) / advantage.std().clamp_min(1e-4)
        tensordict.set(keys.advantage, advantage)
        tensordict.set(keys.value_target, value_target)
        tensordict.set(keys.state_weight, out.state_weight.detach())
        # ... and no transition-gradient signal: nothing is simulated from a done step's noise.
        tensordict.set(keys.transition_advantage, transition_advantage.masked_fill(done, 0.0))
        tensordict.set(keys.log_cumulative_ratio, out.log_cumulative_ratio.detach())
        return tensordict

    def value_estimate(self, tensordict, params=None, target_params=None, time_dim=None, **kwargs):
        """Returns the ratio-weighted value target (runs :meth:`forward` on a shallow copy)."""
        td = self.forward(
            tensordict.copy(), params=params, target_params=target_params, time_dim=time_dim
        )
        return td.get(self.tensor_keys.value_target)
