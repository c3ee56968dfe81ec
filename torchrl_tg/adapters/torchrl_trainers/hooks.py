"""A TorchRL trainer hook that runs the TG loss's own value estimator once per collected batch.

TorchRL's :class:`~torchrl.trainers.ValueEstimatorHook` (what ``PPOTrainer(add_gae=True)``
registers) runs its estimator at the ``pre_epoch`` stage: once per *epoch*, with a critic that has
already moved during the previous epochs. :class:`TGValueEstimatorHook` runs
:class:`~torchrl_tg.objectives.RatioWeightedGAE` at the ``batch_process`` stage instead: once per
collected batch, on the batch *with its time dimension* ``[*B, T]``, before the replay buffer
flattens it, with the critic and the adversary of the moment (the ratios ``p~_theta / p`` of the
adversary that the agent's update is about to be weighted by). This is what the package's own loop
does (``train.py``, ``examples/tg_ppo_minimal.py``).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.trainers import Trainer, TrainerHookBase, ValueEstimatorHook

from torchrl_tg.objectives import RatioWeightedGAE

__all__ = ["TGValueEstimatorHook"]


class TGValueEstimatorHook(TrainerHookBase):
    """Runs ``loss_module.value_estimator`` on every collected batch, before minibatching.

    The estimator is looked up on the loss at every call (``loss.value_estimator``, configured with
    ``loss.make_value_estimator(...)``), so it always uses the loss's own critic and adversary:
    nothing is copied.

    Args:
        loss_module (TGPPOLoss, optional): the loss whose ``value_estimator`` to run. Defaults to
            ``None``: the trainer's ``loss_module``, read when the hook is registered (this is what
            lets a Hydra config list the hook without a reference to the loss).

    Raises:
        ValueError: at :meth:`register`, when the trainer already runs a value estimator
            (``PPOTrainer(add_gae=True)``, the default: pass ``add_gae=False``), when the trainer
            collects asynchronously (there is no collected batch to estimate on), or when a loss
            with an adversary has a value estimator other than :class:`RatioWeightedGAE`.
        TypeError: at :meth:`register`, when the loss has no ``value_estimator``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule as Mod
        >>> from tensordict.nn import ProbabilisticTensorDictModule as Prob
        >>> from tensordict.nn import ProbabilisticTensorDictSequential as Seq
        >>> from torchrl_tg.objectives import TGPPOLoss
        >>> actor = Seq(Mod(torch.nn.Linear(3, 2), ["observation"], ["logits"]),
        ...             Prob(["logits"], ["action"], distribution_class=torch.distributions.Categorical,
        ...                  return_log_prob=True))
        >>> critic = Mod(torch.nn.Linear(3, 1), ["observation"], ["state_value"])
        >>> loss = TGPPOLoss(actor, critic)
        >>> _ = loss.make_value_estimator(gamma=0.9, lmbda=0.95)
        >>> hook = TGValueEstimatorHook(loss)
        >>> T = 5
        >>> batch = TensorDict({"observation": torch.randn(T, 3), "next": {
        ...     "observation": torch.randn(T, 3), "reward": torch.ones(T, 1),
        ...     "done": torch.zeros(T, 1, dtype=torch.bool),
        ...     "terminated": torch.zeros(T, 1, dtype=torch.bool)}}, [T])
        >>> "advantage" in hook(batch).keys()
        True
    """

    def __init__(self, loss_module: Any | None = None) -> None:
        self.loss_module = loss_module

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        """Writes the estimator's outputs (``"advantage"``, ``"value_target"``, ...) into ``batch``."""
        if self.loss_module is None:
            raise RuntimeError(
                "TGValueEstimatorHook has no loss: pass loss_module=... or register it on a "
                "trainer (hook.register(trainer)) first."
            )
        if batch.batch_dims < 1:
            raise ValueError(
                "TGValueEstimatorHook needs the collected batch with its time dimension, got "
                f"batch_size {tuple(batch.batch_size)}."
            )
        with torch.no_grad():
            self.loss_module.value_estimator(batch)
        return batch

    def state_dict(self) -> dict[str, Any]:
        return {}  # the estimator's parameters are the loss's: checkpointed with the loss

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        return

    def register(self, trainer: Trainer, name: str = "tg_value_estimator") -> None:
        """Registers the hook at the trainer's ``batch_process`` stage (once per collected batch)."""
        if self.loss_module is None:
            self.loss_module = trainer.loss_module
        loss = self.loss_module
        if not hasattr(loss, "value_estimator"):
            raise TypeError(
                f"TGValueEstimatorHook needs a loss with a value_estimator, got {type(loss).__name__}."
            )
        if getattr(loss, "adversary_network", None) is not None and not isinstance(
            loss.value_estimator, RatioWeightedGAE
        ):
            raise ValueError(
                "the loss has an adversary but its value estimator is "
                f"{type(loss.value_estimator).__name__}: the adversary's loss needs RatioWeightedGAE "
                "(loss.make_value_estimator('ratio_weighted_gae', gamma=..., lmbda=...))."
            )
        if any(isinstance(m, ValueEstimatorHook) for m in trainer._modules.values()):
            raise ValueError(
                "this trainer already runs a value estimator once per epoch (TorchRL's "
                "ValueEstimatorHook, registered by PPOTrainer(add_gae=True), the default): build the "
                "trainer with add_gae=False so that only the TG loss's estimator runs, once per batch."
            )
        if getattr(trainer, "async_collection", False):
            raise ValueError(
                "TGValueEstimatorHook needs the collected batch: async_collection=True hands the "
                "trainer no batch. Use synchronous collection."
            )
        trainer.register_op("batch_process", self)
        trainer.register_module(name, self)
