"""One optimiser per player inside a TorchRL trainer: the agent's and the adversary's.

TorchRL's trainers step one ``optimizer`` on the sum of the ``loss_*`` entries and clip the
gradients of all its parameters with one ``clip_norm``. The two players of TG-PPO need their own
learning rates and their own clipping (the package clips the agent's gradient norm at 0.5 and
leaves the adversary's unclipped). :class:`TwoPlayerOptimizationStepper` is a TorchRL
:class:`~torchrl.trainers.OptimizationStepper` that does, per minibatch, what the package's own
loop does (``train.py``):

1. ``out = loss(sub_batch)``; zero both players' gradients;
2. one backward of ``sum(out["loss_*"])`` (the players' graphs are disjoint: the agent's losses
   read the adversary only through the detached advantage, ``loss_adversary`` reads the actor and
   critic only detached);
3. clip the agent's gradient norm at ``agent_clip_norm`` and the adversary's at
   ``adversary_clip_norm`` (``None``: no clipping);
4. step the agent's optimiser, then the adversary's (plus ``adversary_steps - 1`` further
   adversary steps on ``loss.loss_adversary(sub_batch)``).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.trainers import OptimizationStepper, Trainer

from torchrl_tg._kwargs import check_positive_int

__all__ = ["TwoPlayerOptimizationStepper"]


def _params(optimizer: torch.optim.Optimizer | None) -> list[torch.nn.Parameter]:
    if optimizer is None:
        return []
    return [p for group in optimizer.param_groups for p in group["params"]]


def _clip(params: list[torch.nn.Parameter], max_norm: float | None) -> torch.Tensor:
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(())
    if max_norm is None:
        return torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
    return torch.nn.utils.clip_grad_norm_(params, max_norm, foreach=True)


class TwoPlayerOptimizationStepper(OptimizationStepper):
    """Steps the agent's and the adversary's optimisers, each with its own gradient clipping.

    Args:
        agent_optimizer (torch.optim.Optimizer): over ``loss.agent_parameters()`` (actor and
            critic), e.g. ``Adam(loss.agent_parameters(), lr=3e-4)``.
        adversary_optimizer (torch.optim.Optimizer, optional): over
            ``loss.adversary_parameters()``. ``None`` for a loss without adversary.

    Keyword Args:
        agent_clip_norm (float, optional): max gradient norm of the agent's parameters. Defaults
            to ``None`` (no clipping).
        adversary_clip_norm (float, optional): max gradient norm of the adversary's parameters.
            Defaults to ``None`` (no clipping, as in the package's loop).
        adversary_steps (int): adversary optimiser steps per minibatch (the config's
            ``adversary.steps_per_round``). Defaults to ``1``.

    Raises:
        ValueError: at construction, a non-positive clip norm or ``adversary_steps < 1``, or two
            optimisers sharing a parameter; at :meth:`register`, an optimiser holding the other
            player's parameters, a trainable parameter of the loss in neither optimiser (e.g. an
            optimiser built on a *copy* of the critic), or an adversary without an optimiser.

    The returned metrics are the loss outputs (detached) plus ``grad_norm_agent`` and
    ``grad_norm_adversary`` (before clipping). Both optimisers' states are in :meth:`state_dict`,
    so a trainer checkpoint resumes them.

    Examples:
        The optimisers are checked against the loss's players when the stepper is registered
        (``make_tg_ppo_trainer`` builds and registers it); at construction, only against each
        other:

        >>> import torch
        >>> agent, adversary = torch.nn.Linear(3, 2), torch.nn.Linear(3, 9)
        >>> stepper = TwoPlayerOptimizationStepper(
        ...     torch.optim.Adam(agent.parameters(), lr=3e-4),
        ...     torch.optim.Adam(adversary.parameters(), lr=3e-4), agent_clip_norm=0.5)
        >>> sorted(stepper.state_dict())
        ['adversary_optimizer', 'agent_optimizer']
        >>> TwoPlayerOptimizationStepper(torch.optim.Adam(agent.parameters()),
        ...                              torch.optim.Adam(agent.parameters()))
        Traceback (most recent call last):
        ...
        ValueError: agent_optimizer and adversary_optimizer share 2 parameter(s): build them from loss.agent_parameters() and loss.adversary_parameters().
    """

    def __init__(
        self,
        agent_optimizer: torch.optim.Optimizer,
        adversary_optimizer: torch.optim.Optimizer | None = None,
        *,
        agent_clip_norm: float | None = None,
        adversary_clip_norm: float | None = None,
        adversary_steps: int = 1,
    ) -> None:
        if not isinstance(agent_optimizer, torch.optim.Optimizer):
            raise TypeError(
                f"agent_optimizer must be a torch.optim.Optimizer, got {type(agent_optimizer).__name__}."
            )
        if adversary_optimizer is not None and not isinstance(
            adversary_optimizer, torch.optim.Optimizer
        ):
            raise TypeError(
                "adversary_optimizer must be a torch.optim.Optimizer or None, got "
                f"{type(adversary_optimizer).__name__}."
            )
        for name, value in (
            ("agent_clip_norm", agent_clip_norm),
            ("adversary_clip_norm", adversary_clip_norm),
        ):
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be > 0 or None, got {value!r}.")
        check_positive_int("adversary_steps", adversary_steps)
        shared = {id(p) for p in _params(agent_optimizer)} & {
            id(p) for p in _params(adversary_optimizer)
        }
        if shared:
            raise ValueError(
                f"agent_optimizer and adversary_optimizer share {len(shared)} parameter(s): build "
                "them from loss.agent_parameters() and loss.adversary_parameters()."
            )
        self.agent_optimizer = agent_optimizer
        self.adversary_optimizer = adversary_optimizer
        self.agent_clip_norm = agent_clip_norm
        self.adversary_clip_norm = adversary_clip_norm
        self.adversary_steps = adversary_steps
        self._agent_params = _params(agent_optimizer)
        self._adversary_params = _params(adversary_optimizer)

    def check_loss(self, loss_module: Any) -> None:
        """Checks that the optimisers hold exactly the loss's own parameters, split by player.

        Raises:
            ValueError: see the class docstring.
        """
        agent = {id(p) for p in loss_module.agent_parameters() if p.requires_grad}
        adversary = {id(p) for p in loss_module.adversary_parameters() if p.requires_grad}
        in_agent = {id(p) for p in self._agent_params}
        in_adversary = {id(p) for p in self._adversary_params}
        if in_agent & adversary:
            raise ValueError(
                "agent_optimizer holds adversary parameters: build it from loss.agent_parameters()."
            )
        if in_adversary & agent:
            raise ValueError(
                "adversary_optimizer holds actor/critic parameters: build it from "
                "loss.adversary_parameters()."
            )
        if adversary and self.adversary_optimizer is None:
            raise ValueError(
                "the loss has an adversary but no adversary_optimizer was given: pass "
                "adversary_optimizer=torch.optim.Adam(loss.adversary_parameters(), lr=...)."
            )
        for player, wanted, held in (("agent", agent, in_agent), ("adversary", adversary, in_adversary)):
            missing = wanted - held
            if missing:
                raise ValueError(
                    f"{len(missing)} trainable {player} parameter(s) of the loss are not in the "
                    f"{player}'s optimizer (was it built on a copy of the networks?): build it from "
                    f"loss.{player}_parameters()."
                )

    def step(self, trainer: Trainer, sub_batch: TensorDictBase) -> TensorDictBase:
        """One update of both players on ``sub_batch``; returns detached metrics."""
        loss_module = trainer.loss_module
        out = loss_module(sub_batch)
        self.agent_optimizer.zero_grad(set_to_none=True)
        if self.adversary_optimizer is not None:
            self.adversary_optimizer.zero_grad(set_to_none=True)
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        agent_norm = _clip(self._agent_params, self.agent_clip_norm)
        adversary_norm = _clip(self._adversary_params, self.adversary_clip_norm)
        self.agent_optimizer.step()
        if self.adversary_optimizer is not None:
            self.adversary_optimizer.step()
            for _ in range(self.adversary_steps - 1):
                self.adversary_optimizer.zero_grad(set_to_none=True)
                loss_module.loss_adversary(sub_batch)["loss_adversary"].backward()
                _clip(self._adversary_params, self.adversary_clip_norm)
                self.adversary_optimizer.step()
        metrics = out.detach()
        metrics.set("grad_norm_agent", agent_norm.detach())
        metrics.set("grad_norm_adversary", adversary_norm.detach())
        return metrics

    def state_dict(self) -> dict[str, Any]:
        return {
            "agent_optimizer": self.agent_optimizer.state_dict(),
            "adversary_optimizer": (
                self.adversary_optimizer.state_dict() if self.adversary_optimizer is not None else {}
            ),
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.agent_optimizer.load_state_dict(state_dict["agent_optimizer"])
        if self.adversary_optimizer is not None and state_dict.get("adversary_optimizer"):
            self.adversary_optimizer.load_state_dict(state_dict["adversary_optimizer"])

    def register(self, trainer: Trainer, name: str = "optimization_stepper") -> None:
        """Makes this the trainer's optimisation step (after checking the optimisers' parameters)."""
        self.check_loss(trainer.loss_module)
        if getattr(trainer, "optimizer", None) is not None:
            raise ValueError(
                "the trainer already has an optimizer: build it with optimizer=None, the two "
                "players' optimisers live in TwoPlayerOptimizationStepper."
            )
        trainer.optimization_stepper = self
        super().register(trainer, name)
