"""The training loop (agent and transition adversary) as a reusable component, and its updaters.

(Over 600 lines because the loop and the updaters' one minibatch loop are kept side by side: the loop calls nothing else.)

:class:`Trainer` is the one loop of the package: ``collect -> prepare -> update -> finish`` per
batch, with hooks, pre-emption signals and a non-finite check. What a batch's update *is* belongs
to its updater:

- :class:`LossModuleUpdater`: a TorchRL loss module's ``forward`` on tensordict rows;
- :class:`FusedUpdater`: the tensor-level objective equal to it
  (:class:`~torchrl_tg.objectives.fused.FusedPPOObjective`);
- :class:`~torchrl_tg.training.seeds.SeedGroupUpdater`: S seeds' fused objectives on stacked
  parameters, for a seed group (``num_seeds=S``), whose collector is a
  :class:`~torchrl_tg.collectors.seeds.SeedGroupCollector`.

The first two share :class:`MinibatchUpdater`'s epochs of shuffled minibatch steps for both players
(the :class:`PlayerSchedule` says who steps when). A seed group is a Trainer with ``members``: the
per-seed Trainers that hold each seed's loss, optimisers, counters and hooks (evaluation, logging,
checkpoints), exactly as a single run holds them; the group's collector and updater do the shared
work and each member's bookkeeping runs through the member's own methods.

Hooks are registered on this loop's own stages (``on_batch``, ``before_update``,
``after_minibatch``, ``add_metrics``, ``log``, ``after_batch``; see :meth:`Trainer.register_op`),
named for when they run and called with this loop's signatures. They are deliberately not
TorchRL's stage names: ``torchrl.trainers.Trainer``'s hooks have other signatures and cannot run
here. The way into TorchRL's own loop is ``torchrl_tg.adapters.torchrl_trainers`` (CONTRIBUTING.md,
"One loop", says why the package keeps its own).

:func:`~torchrl_tg.training.build.from_config` builds a Trainer from the Hydra config and
:func:`~torchrl_tg.training.job.run` runs a job (what ``train.py`` calls);
``examples/tg_ppo_trainer.py`` builds one by hand from TorchRL objects.
"""

from __future__ import annotations

import math
import signal
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase

#: the stages hooks can be registered on (see :meth:`Trainer.register_op`).
STAGES = ("on_batch", "before_update", "after_minibatch", "add_metrics", "log", "after_batch")

#: loss-module outputs logged under ``adversary/`` rather than ``train/``.
ADVERSARY_METRICS = frozenset({"loss_adversary", "kl", "ratio_mean", "ratio_max", "ess"})

#: the signals that make the trainer checkpoint and stop: SLURM sends SIGTERM (and, with
#: ``--signal=USR1@120``, SIGUSR1 two minutes early) before pre-emption; submitit's launcher asks
#: for SIGUSR2 and requeues the job from its own handler, which the trainer calls after saving.
PREEMPTION_SIGNALS = (signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2)


class NonFiniteError(RuntimeError):
    """A loss, gradient norm or parameter became NaN or infinite; the message names it and the frame."""


# ------------------------------------------------------------------------------------ schedule
@dataclass(frozen=True)
class PlayerSchedule:
    """Which player steps on which minibatch.

    The agent steps on every minibatch. The adversary takes its turn on every ``update_every``-th
    agent step (1: strict alternation, thesis Algorithm 3), and a turn is ``steps_per_round``
    optimiser steps on the same minibatch. ``adversary=False`` (no adversary) never gives it a turn.

    Examples:
        >>> s = PlayerSchedule(update_every=2, steps_per_round=3)
        >>> [s.adversary_turn(i) for i in range(4)], s.extra_adversary_steps
        ([True, False, True, False], 2)
    """

    adversary: bool = True
    update_every: int = 1
    steps_per_round: int = 1

    def __post_init__(self) -> None:
        if self.update_every < 1:
            raise ValueError(f"update_every must be >= 1, got {self.update_every}")
        if self.steps_per_round < 1:
            raise ValueError(f"steps_per_round must be >= 1, got {self.steps_per_round}")

    def adversary_turn(self, agent_step: int) -> bool:
        """Whether the adversary steps together with agent step ``agent_step`` (0-based, per batch)."""
        return self.adversary and agent_step % self.update_every == 0

    @property
    def extra_adversary_steps(self) -> int:
        """Adversary-only optimiser steps after the joint step of a turn."""
        return self.steps_per_round - 1 if self.adversary else 0


# ------------------------------------------------------------------------------------ updaters
class MinibatchUpdater:
    """A single run's update: epochs of shuffled minibatch steps for both players.

    Subclasses say how a minibatch's losses are computed (:meth:`gather`, :meth:`losses`,
    :meth:`adversary_loss`, :meth:`adversary_losses`); the steps, the players' schedule, gradient
    clipping, estimate refreshes and strict alternation are here, once.
    """

    # ---------------------------------------------------------------- the trainer's protocol
    def collected(self, trainer: Trainer, batch: TensorDictBase) -> TensorDictBase:
        """The trainer's bookkeeping of a collected batch (a group splits it per member)."""
        trainer.record_batch(batch)
        return batch

    def prepare(self, trainer: Trainer, batch: TensorDictBase, *, scale_rewards: bool = True,
                estimate: bool = True) -> TensorDictBase:
        """Sets the agent's learning rate, scales rewards, and writes advantages and value targets."""
        if trainer.lr_schedule is not None:
            lr = trainer.lr_schedule(trainer.iteration)
            for g in trainer.optimizers["agent"].param_groups:
                g["lr"] = lr
        if trainer.reward_scaler is not None and scale_rewards:
            batch["next", "reward"] = trainer.reward_scaler.scale(batch["next", "reward"], batch["next", "done"])
        if estimate:
            with torch.no_grad():
                trainer.loss.value_estimator(batch)
        return batch

    def update(self, trainer: Trainer, batch: TensorDictBase) -> dict[str, float]:
        """Epochs of shuffled minibatch steps for both players; the mean of each scalar output."""
        trainer.run_hooks("before_update")
        if trainer.alternation == "strict" and trainer.schedule.adversary:
            return self._update_strict(trainer, batch)
        schedule, optimizers = trainer.schedule, trainer.optimizers
        extra_steps = schedule.extra_adversary_steps
        means = _MetricMeans()
        n_updates = 0
        for data, idx in self._minibatches(trainer, batch):
            adversary_turn = schedule.adversary_turn(n_updates)
            out = self.losses(data, idx, with_adversary=adversary_turn)
            for opt in optimizers.values():
                opt.zero_grad(set_to_none=True)
            # one backward for both players: their graphs are disjoint (tests/test_tg_loss.py)
            sum(v for k, v in out.items() if k.startswith("loss_")).backward()
            self._clip_agent_grad(trainer, means)
            optimizers["agent"].step()
            if adversary_turn:
                optimizers["adversary"].step()
                for _extra in range(extra_steps):
                    optimizers["adversary"].zero_grad(set_to_none=True)
                    self.adversary_loss(data, idx).backward()
                    optimizers["adversary"].step()
            n_updates += 1
            self._record(trainer, means, out, adversary_turn)
        return self._finish_update(trainer, batch, means)

    def finish(self, trainer: Trainer, batch: TensorDictBase, losses: dict[str, float], collect_s: float,
               update_s: float) -> dict[str, float]:
        """The batch's metrics and the log and ``after_batch`` hooks (:meth:`Trainer.finish_step`)."""
        return trainer.finish_step(batch, losses, collect_s, update_s)

    def save(self, trainer: Trainer) -> None:
        if trainer.save_fn is not None:
            trainer.save_fn(trainer)

    # ------------------------------------------------------------------------ the steps
    def _minibatches(self, trainer: Trainer, batch: TensorDictBase):
        """Yields ``(data, idx)``: ``num_epochs`` shuffled passes over ``batch`` in minibatches.

        ``data`` is the updater's view of the flattened batch, gathered when the first minibatch is
        asked for; with ``refresh_estimates="epoch"`` the estimates are rerun (and ``data``
        gathered again) before every epoch after the first.
        """
        flat = batch.reshape(-1)
        data = self.gather(flat)
        for epoch in range(trainer.num_epochs):
            if epoch > 0 and trainer.refresh_estimates_every == "epoch":
                trainer.refresh_estimates(batch)
                flat = batch.reshape(-1)
                data = self.gather(flat)
            perm = torch.randperm(flat.numel(), device=flat.device)
            for start in range(0, flat.numel(), trainer.minibatch_size):
                yield data, perm[start : start + trainer.minibatch_size]

    @staticmethod
    def _clip_agent_grad(trainer: Trainer, means: _MetricMeans) -> None:
        """Clips the agent's gradient norm at ``max_grad_norm`` (if set) and records the norm."""
        if trainer.max_grad_norm is not None:
            means.add_grad_norm(
                torch.nn.utils.clip_grad_norm_(trainer.agent_params, trainer.max_grad_norm, foreach=True)
            )

    @staticmethod
    def _record(trainer: Trainer, means: _MetricMeans, out: dict[str, torch.Tensor], adversary_turn: bool) -> None:
        """Adds a step's scalar outputs to ``means`` and runs the ``after_minibatch`` hooks."""
        means.add(out)
        trainer.run_hooks("after_minibatch", trainer, out, adversary_turn)

    @staticmethod
    def _finish_update(trainer: Trainer, batch: TensorDictBase, means: _MetricMeans) -> dict[str, float]:
        """Updates the observation statistics from ``batch``; returns the checked means."""
        trainer.update_observation_statistics(batch)
        result = means.result()
        trainer.check_finite(result)
        return result

    def _update_strict(self, trainer: Trainer, batch: TensorDictBase) -> dict[str, float]:
        """Strict alternation: the adversary's epochs (agent frozen), new estimates, the agent's epochs."""
        schedule, optimizers = trainer.schedule, trainer.optimizers
        means = _MetricMeans()
        # the adversary's turn: the agent is frozen (its optimiser does not step)
        for n_adv, (data, idx) in enumerate(self._minibatches(trainer, batch)):
            if not schedule.adversary_turn(n_adv):
                continue
            for step in range(schedule.steps_per_round):
                optimizers["adversary"].zero_grad(set_to_none=True)
                out = self.adversary_losses(data, idx)
                out["loss_adversary"].backward()
                optimizers["adversary"].step()
                if step == 0:
                    self._record(trainer, means, out, True)
        # the agent's turn, on estimates under the updated adversary; the adversary is frozen
        trainer.refresh_estimates(batch)
        for data, idx in self._minibatches(trainer, batch):
            out = self.losses(data, idx, with_adversary=False)
            for k in ADVERSARY_METRICS:  # the loss module computes them anyway; not this turn's
                out.pop(k, None)
            optimizers["agent"].zero_grad(set_to_none=True)
            sum(v for k, v in out.items() if k.startswith("loss_")).backward()
            self._clip_agent_grad(trainer, means)
            optimizers["agent"].step()
            self._record(trainer, means, out, False)
        return self._finish_update(trainer, batch, means)

    # -------------------------------------------------------------- what subclasses compute
    def gather(self, flat: TensorDictBase) -> Any:
        raise NotImplementedError

    def losses(self, data: Any, idx: torch.Tensor, *, with_adversary: bool) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def adversary_loss(self, data: Any, idx: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def adversary_losses(self, data: Any, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        raise NotImplementedError


class LossModuleUpdater(MinibatchUpdater):
    """Minibatch losses from a TorchRL loss module on rows of the flattened batch.

    Args:
        loss: ``ClipPPOLoss``/``PPOLoss`` or a TG loss (``TGPPOLoss``, ``TGACLoss``, ``TGPGLoss``);
            a TG loss's ``loss_adversary`` output is dropped on turns that are not the adversary's.
    """

    def __init__(self, loss: torch.nn.Module) -> None:
        self.loss = loss

    def gather(self, flat: TensorDictBase) -> TensorDictBase:
        """The per-batch data the minibatch steps index (the flat tensordict itself)."""
        return flat

    def losses(self, data: TensorDictBase, idx: torch.Tensor, *, with_adversary: bool) -> dict[str, torch.Tensor]:
        out = dict(self.loss(data[idx]).items())
        if not with_adversary:
            out.pop("loss_adversary", None)
        return out

    def adversary_loss(self, data: TensorDictBase, idx: torch.Tensor) -> torch.Tensor:
        return self.loss.loss_adversary(data[idx])["loss_adversary"]

    def adversary_losses(self, data: TensorDictBase, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        """``loss_adversary`` and its diagnostics alone (the agent's losses are not computed)."""
        return dict(self.loss.loss_adversary(data[idx]).items())


class FusedUpdater(MinibatchUpdater):
    """Minibatch losses from :class:`~torchrl_tg.objectives.fused.FusedPPOObjective` (same numbers, faster).

    Args:
        objective: the fused objective built from the loss module it stands in for.
    """

    def __init__(self, objective: torch.nn.Module) -> None:
        self.objective = objective

    def gather(self, flat: TensorDictBase) -> dict[str, torch.Tensor]:
        return self.objective.gather(flat)

    def losses(self, data: dict, idx: torch.Tensor, *, with_adversary: bool) -> dict[str, torch.Tensor]:
        return dict(self.objective(data, idx, with_adversary=with_adversary))

    def adversary_loss(self, data: dict, idx: torch.Tensor) -> torch.Tensor:
        return self.objective.adversary_loss(data, idx)["loss_adversary"]

    def adversary_losses(self, data: dict, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        """``loss_adversary`` and its diagnostics alone (the agent's losses are not computed)."""
        return dict(self.objective.adversary_loss(data, idx))


class _MetricMeans:
    """Running means of an update's scalar outputs, and of the agent's gradient norm."""

    def __init__(self) -> None:
        self.sums: dict[str, list[float]] = {}  # metric -> [total, count]
        self.grad_norm_sum: torch.Tensor | None = None
        self.grad_norms = 0

    def add(self, out: dict[str, torch.Tensor]) -> None:
        for k, v in out.items():
            if v.numel() == 1:
                acc = self.sums.setdefault(k, [0.0, 0])
                acc[0] += float(v.detach())
                acc[1] += 1

    def add_grad_norm(self, norm: torch.Tensor) -> None:
        self.grad_norm_sum = norm if self.grad_norm_sum is None else self.grad_norm_sum + norm
        self.grad_norms += 1

    def result(self) -> dict[str, float]:
        means = {k: total / count for k, (total, count) in self.sums.items()}
        if self.grad_norm_sum is not None:
            means["grad_norm"] = float(self.grad_norm_sum) / self.grad_norms
        return means


# ------------------------------------------------------------------------------------- trainer
class Trainer:
    """Collects batches and trains the agent (and the adversary, if any) on them.

    Args:
        collector: any iterable of ``[env, time]`` (or ``[time]``) batches with TorchRL's keys
            (``Collector``, ``MultiSyncCollector``, :class:`~torchrl_tg.collectors.VectorCollector`).
        loss: the loss module; its ``value_estimator`` runs once per batch in :meth:`prepare`.
        optimizers: ``{"agent": ...}`` and, with an adversary, ``{"adversary": ...}``.

    Keyword Args:
        total_frames (int): frames to train for (counting frames done before a resume).
        num_epochs (int): passes over each batch.
        minibatch_size (int): rows per minibatch step.
        updater: :class:`LossModuleUpdater` (default), :class:`FusedUpdater`, or a seed group's
            :class:`~torchrl_tg.training.seeds.SeedGroupUpdater` (with ``members``).
        schedule (PlayerSchedule): the players' turns (default: the adversary, if there is an
            ``"adversary"`` optimiser, on every agent step).
        reward_scaler: optional ``RewardScaler`` applied to ``("next", "reward")`` before estimation.
        observation_normalizer: optional ``ObservationNormalizer`` updated after each batch's steps.
        max_grad_norm (float, optional): clips the agent's gradient norm (the adversary is not clipped).
        lr_schedule (callable, optional): ``iteration -> lr`` for the agent, set before each update.
        frames, iteration (int): counters to start from (a resumed run).
        stop_after_frames (int, optional): stop early at this many frames (the run stays resumable).
        device: where batches are moved before the update.
        refresh_estimates (str): ``"batch"`` (default): the value estimator runs once per batch, in
            :meth:`prepare`; ``"epoch"``: it is rerun (with the current critic and adversary, see
            :meth:`refresh_estimates`) before every epoch after the first, so the ratio-weighted
            advantages and the adversary's ``psi`` do not go stale over the batch's steps.
        alternation (str): ``"simultaneous"`` (default): both players step on every minibatch, from
            the same estimates; ``"strict"`` (thesis 3.4: "first fix the policy ... followed by gradient
            ascent on pi with p~ fixed"): the adversary's epochs run first with the agent frozen, the
            estimates are recomputed with the updated adversary, then the agent's epochs run with the
            adversary frozen.
        members (sequence of Trainer, optional): a seed group's per-seed trainers; their hooks,
            counters and checkpoints are the seeds' own, and this trainer's loop drives them.

    Examples:
        >>> s = PlayerSchedule(adversary=False)
        >>> s.adversary_turn(0)
        False
    """

    def __init__(
        self,
        collector: Any,
        loss: torch.nn.Module,
        optimizers: dict[str, torch.optim.Optimizer],
        *,
        total_frames: int,
        num_epochs: int,
        minibatch_size: int,
        updater: MinibatchUpdater | Any | None = None,
        schedule: PlayerSchedule | None = None,
        reward_scaler: Any | None = None,
        observation_normalizer: Any | None = None,
        max_grad_norm: float | None = None,
        lr_schedule: Callable[[int], float] | None = None,
        frames: int = 0,
        iteration: int = 0,
        stop_after_frames: int | None = None,
        device: torch.device | str = "cpu",
        refresh_estimates: str = "batch",
        alternation: str = "simultaneous",
        members: Sequence[Trainer] | None = None,
    ) -> None:
        if refresh_estimates not in ("batch", "epoch"):
            raise ValueError(f"refresh_estimates must be 'batch' or 'epoch', got {refresh_estimates!r}")
        if alternation not in ("simultaneous", "strict"):
            raise ValueError(f"alternation must be 'simultaneous' or 'strict', got {alternation!r}")
        if "agent" not in optimizers:
            raise ValueError(f"optimizers must hold an 'agent' optimiser, got keys {sorted(optimizers)}")
        if num_epochs < 1 or minibatch_size < 1:
            raise ValueError(f"num_epochs and minibatch_size must be >= 1, got {num_epochs}, {minibatch_size}")
        self.collector = collector
        self.loss = loss
        self.optimizers = optimizers
        self.updater = updater if updater is not None else LossModuleUpdater(loss)
        self.schedule = schedule if schedule is not None else PlayerSchedule(adversary="adversary" in optimizers)
        if self.schedule.adversary and "adversary" not in optimizers:
            raise ValueError("the schedule gives the adversary turns but optimizers has no 'adversary'")
        self.reward_scaler = reward_scaler
        self.observation_normalizer = observation_normalizer
        self.total_frames = int(total_frames)
        self.num_epochs = int(num_epochs)
        self.minibatch_size = int(minibatch_size)
        self.max_grad_norm = max_grad_norm
        self.lr_schedule = lr_schedule
        self.frames = int(frames)
        self.iteration = int(iteration)
        self.stop_after_frames = stop_after_frames
        self.device = torch.device(device)
        self.refresh_estimates_every = refresh_estimates
        self.alternation = alternation
        #: the trainers whose bookkeeping this loop drives: a seed group's seeds, or this one alone
        self.members: tuple[Trainer, ...] = tuple(members) if members else (self,)
        self.metrics: dict[str, float] = {}
        self.recent_returns: list[float] = []
        self.save_fn: Callable[[Trainer], Any] | None = None
        self.preempt_fn: Callable[[Trainer], Any] | None = None  # after the pre-emption checkpoint
        self.checkpoint_path = None
        self.stop_signal: int | None = None
        self._hooks: dict[str, list[Callable]] = {stage: [] for stage in STAGES}
        self._data_iter = None
        self.agent_params = [p for g in optimizers["agent"].param_groups for p in g["params"]]
        self._all_params = [p for o in optimizers.values() for g in o.param_groups for p in g["params"]]

    # -------------------------------------------------------------------------------- hooks
    def register_op(self, stage: str, op: Callable) -> None:
        """Adds ``op`` to ``stage`` (called in registration order).

        - ``on_batch(batch)``: right after collection, before :meth:`prepare`;
        - ``before_update()``: before the minibatch steps of a batch;
        - ``after_minibatch(trainer, losses, adversary_turn)``: after each minibatch's optimiser steps,
          with that minibatch's loss outputs and whether the adversary stepped (a KL controller);
        - ``add_metrics(trainer) -> dict | None``: metrics to add (evaluation);
        - ``log(trainer, metrics)``: sees the batch's metrics (logging);
        - ``after_batch(trainer)``: last, once per batch (checkpoints, progress bar).

        An op with a ``close()`` method is closed by :meth:`close`.
        """
        if stage not in self._hooks:
            raise ValueError(f"unknown stage {stage!r}; expected one of {STAGES} (this loop's own stages; "
                             "TorchRL's trainer hooks go through torchrl_tg.adapters.torchrl_trainers)")
        self._hooks[stage].append(op)

    def hooks(self, stage: str) -> tuple[Callable, ...]:
        """The ops registered on ``stage``, in calling order."""
        if stage not in self._hooks:
            raise ValueError(f"unknown stage {stage!r}; expected one of {STAGES}")
        return tuple(self._hooks[stage])

    def run_hooks(self, stage: str, *args: Any) -> list[Any]:
        """Calls the ops of ``stage`` with ``args``, in order; returns their results."""
        return [op(*args) for op in self._hooks[stage]]

    @property
    def limit(self) -> int:
        """The frame count this call of :meth:`train` stops at."""
        return min(self.stop_after_frames or self.total_frames, self.total_frames)

    # ------------------------------------------------------------------------------- stages
    def collect(self) -> Any:
        """Takes the next batch from the collector and does its bookkeeping (:meth:`record_batch`).

        Returns the batch; a seed group returns one batch per member.
        """
        if self._data_iter is None:
            self._data_iter = iter(self.collector)
        batch = next(self._data_iter).to(self.device)  # a no-op unless collection ran elsewhere
        return self.updater.collected(self, batch)

    def record_batch(self, batch: TensorDictBase) -> None:
        """Counts a collected batch's frames, the iteration and finished episodes; runs ``on_batch``."""
        self.frames += batch.numel()
        self.iteration += 1
        self.metrics = {}
        done = batch["next", "done"]
        if done.any():
            finished = batch["next", "episode_reward"][done]
            self.recent_returns = (self.recent_returns + finished.tolist())[-100:]
            self.metrics["train/episode_return"] = float(finished.mean())
            self.metrics["train/episode_length"] = float(batch["next", "step_count"][done].float().mean())
        self.run_hooks("on_batch", batch)

    def prepare(self, batch: Any, **kwargs: Any) -> Any:
        """Sets the agent's learning rate, scales rewards, and writes advantages and value targets.

        ``scale_rewards=False`` and ``estimate=False`` leave out the reward scaler and the value
        estimator (a seed group's updater runs them for all its seeds at once).
        """
        return self.updater.prepare(self, batch, **kwargs)

    def update(self, batch: Any) -> Any:
        """The updater's epochs of minibatch steps; returns the mean of each scalar output.

        Raises:
            NonFiniteError: a loss, the agent's gradient norm or a parameter is not finite.
        """
        return self.updater.update(self, batch)

    def update_observation_statistics(self, batch: TensorDictBase) -> None:
        """Feeds the batch's observations to the observation normaliser (after the batch's steps)."""
        if self.observation_normalizer is not None:
            obs = batch["observation"]
            self.observation_normalizer.update(obs.reshape(-1, obs.shape[-1]))

    def refresh_estimates(self, batch: TensorDictBase) -> TensorDictBase:
        """Reruns the loss's value estimator on ``batch`` with the current critic and adversary.

        With nominal collection the adversary is rerun first (its log-ratios, KL and logits are
        replaced by the current ones); with adversarial collection the stored outputs are kept,
        because they describe the kernel that collected the data (the behaviour kernel). The
        rewards are not rescaled again, and the collected ``state_value`` (PPO's value-clipping
        anchor) is kept.
        """
        adversary = getattr(self.loss, "adversary_network", None)
        value_key = self.loss.tensor_keys.value
        anchor = batch.get(value_key, None)
        with torch.no_grad():
            if adversary is not None and getattr(self.loss, "collection", "nominal") == "nominal":
                out = adversary(batch.select(*adversary.in_keys, strict=False))
                for k in adversary.out_keys:
                    batch.set(k, out.get(k))
            self.loss.value_estimator(batch)
        if anchor is not None:
            batch.set(value_key, anchor)
        return batch

    def check_finite(self, means: dict[str, float]) -> None:
        """Raises :class:`NonFiniteError` if a loss, the gradient norm or a parameter is not finite."""
        where = f"at frame {self.frames} (iteration {self.iteration})"
        for k, v in means.items():
            if (k.startswith("loss_") or k == "grad_norm") and not math.isfinite(v):
                raise NonFiniteError(
                    f"non-finite {k} ({v}) {where}; stopped before checkpointing this batch, so "
                    f"{self._last_good_state()} (lower the learning rates or check the inputs)"
                )
        flat = torch.cat([p.detach().reshape(-1) for p in self._all_params])
        if not bool(torch.isfinite(flat).all()):
            raise NonFiniteError(
                f"non-finite parameter values {where}; stopped before checkpointing this batch, so "
                f"{self._last_good_state()}"
            )

    def _last_good_state(self) -> str:
        """What a user can go back to after a non-finite stop: the checkpoint, if one was written."""
        paths = [m.checkpoint_path for m in self.members]
        written = [Path(p) for p in paths if p is not None and Path(p).is_file()]
        if written and len(written) == len(paths):
            where = str(written[0]) if len(written) == 1 else f"{written[0]} and the other members'"
            return f"the last checkpoint ({where}) is the last good state"
        return "no checkpoint had been written yet: nothing to go back to, start the run afresh"

    def step(self) -> Any:
        """One batch: collect, prepare, update, refresh the collector's weights, run the hooks.

        Returns the batch's metrics (a seed group: one dict per member).
        """
        from torchrl import timeit

        with timeit("collect"):
            batch = self.collect()
        with timeit("update"):
            self.prepare(batch)
            losses = self.update(batch)
        self.collector.update_policy_weights_()
        times = timeit.todict(percall=False)
        return self.updater.finish(self, batch, losses, times.get("collect", 0.0), times.get("update", 0.0))

    def finish_step(self, batch: TensorDictBase, losses: dict[str, float], collect_s: float, update_s: float,
                    *, extra: dict[str, float] | None = None) -> dict[str, float]:
        """The end of :meth:`step`: the batch's metrics, then the log and ``after_batch`` hooks.

        Losses go under ``adversary/`` or ``train/``, with the learning rate, the phase times and
        frames/s (``extra`` is added after them; a seed group adds its aggregate frames/s).
        """
        from torchrl import timeit

        metrics = self.metrics
        for k, v in losses.items():
            prefix = "adversary/" if k in ADVERSARY_METRICS else "train/"
            metrics[prefix + (k if k != "loss_adversary" else "loss")] = v
        metrics["train/lr"] = self.optimizers["agent"].param_groups[0]["lr"]
        metrics["time/collect"] = collect_s
        metrics["time/update"] = update_s
        metrics["time/fps"] = batch.numel() / max(collect_s + update_s, 1e-9)
        metrics.update(extra or {})
        timeit.erase()
        for result in self.run_hooks("add_metrics", self):
            metrics.update(result or {})
        self.run_hooks("log", self, metrics)
        self.run_hooks("after_batch", self)
        return metrics

    def save(self) -> None:
        """Writes a checkpoint (a seed group: every member's) through the updater."""
        self.updater.save(self)

    def train(self) -> None:
        """Steps until ``total_frames`` (or ``stop_after_frames``, or a pre-emption signal), then saves.

        A :data:`PREEMPTION_SIGNALS` signal ends the current batch, writes a checkpoint, calls each
        member's :attr:`preempt_fn` and returns with :attr:`stop_signal` set (on every member); if
        another handler was installed for that signal before (submitit's requeue handler), it is
        called last.
        """
        from torchrl import timeit

        previous = self._install_signal_handlers()
        try:
            timeit.erase()
            while self.frames < self.limit and self.stop_signal is None:
                self.step()
            self.save()
            if self.stop_signal is not None:
                for m in self.members:
                    if m.preempt_fn is not None:
                        m.preempt_fn(m)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        chained = previous.get(self.stop_signal)
        if callable(chained):
            chained(self.stop_signal, None)

    def _install_signal_handlers(self) -> dict[int, Any]:
        import threading

        if threading.current_thread() is not threading.main_thread():
            return {}  # signal handlers can only be set from the main thread

        def handler(signum, frame):  # noqa: ARG001
            self.stop_signal = signum
            for m in self.members:
                m.stop_signal = signum

        return {sig: signal.signal(sig, handler) for sig in PREEMPTION_SIGNALS}

    def close(self) -> None:
        """Shuts the collector down and closes every hook that has a ``close()`` (a group: its members')."""
        if self.members != (self,):
            for m in self.members:
                m.close()
            return
        self.collector.shutdown()
        for ops in self._hooks.values():
            for op in ops:
                if callable(getattr(op, "close", None)):
                    op.close()
