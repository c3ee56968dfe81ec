"""The two-player training loop (agent and transition adversary) as a reusable component.

:class:`Trainer` runs ``collect -> prepare -> update`` on any TorchRL collector and loss module:

- :meth:`Trainer.collect` takes the next batch and counts frames and finished episodes;
- :meth:`Trainer.prepare` scales rewards and runs the loss's value estimator once on the batch
  *with its time dimension* (the ratio-weighted GAE needs the trajectory order);
- :meth:`Trainer.update` runs the epochs of shuffled minibatch steps for both players, as the
  :class:`PlayerSchedule` says, through an updater: :class:`LossModuleUpdater` (the loss module's
  ``forward`` on tensordict rows) or :class:`FusedUpdater` (the tensor-level objective equal to it).

Evaluation, logging and checkpointing are hooks registered on stages named after TorchRL's
``torchrl.trainers.Trainer``: ``batch_process``, ``pre_optim_steps``, ``post_optim``,
``pre_steps_log``, ``post_steps_log`` and ``post_steps``.

Why not ``torchrl.trainers.Trainer`` itself: its loop steps one optimiser on the sum of a loss
module's outputs per sampled minibatch. TG training needs two players with their own optimisers,
gradient clipping and turn schedule, the value estimator run once per batch before shuffling, the
fused minibatch path, and exact resume (simulator snapshots); the stage names are kept so hooks
read the same. :func:`run` builds a Trainer from the Hydra config (what ``train.py`` calls), and
``examples/tg_ppo_trainer.py`` builds one by hand from TorchRL objects.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase

#: the stages hooks can be registered on (see :meth:`Trainer.register_op`).
STAGES = ("batch_process", "pre_optim_steps", "post_optim", "pre_steps_log", "post_steps_log", "post_steps")

#: loss-module outputs logged under ``adversary/`` rather than ``train/``.
ADVERSARY_METRICS = frozenset({"loss_adversary", "kl", "ratio_mean", "ratio_max", "ess"})

#: the signals that make the trainer checkpoint and stop: SLURM sends SIGTERM (and, with
#: ``--signal=USR1@120``, SIGUSR1 two minutes early) before pre-emption; submitit's launcher asks
#: for SIGUSR2 and requeues the job from its own handler, which the trainer calls after saving.
PREEMPTION_SIGNALS = (signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2)

#: marker file written beside the checkpoint of a run stopped by a signal; a rerun of the same
#: command into the same directory (a requeued job) resumes from that checkpoint.
PREEMPTED_MARKER = "PREEMPTED"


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
class LossModuleUpdater:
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


class FusedUpdater:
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
        updater: :class:`LossModuleUpdater` (default) or :class:`FusedUpdater`.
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
            adversary frozen (see :meth:`update`).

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
        updater: LossModuleUpdater | FusedUpdater | None = None,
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
        self.metrics: dict[str, float] = {}
        self.recent_returns: list[float] = []
        self.save_fn: Callable[[Trainer], Any] | None = None
        self.preempt_fn: Callable[[Trainer], Any] | None = None  # after the pre-emption checkpoint
        self.stop_signal: int | None = None
        self._hooks: dict[str, list[Callable]] = {stage: [] for stage in STAGES}
        self._data_iter = None
        self._agent_params = [p for g in optimizers["agent"].param_groups for p in g["params"]]
        self._all_params = [p for o in optimizers.values() for g in o.param_groups for p in g["params"]]

    # -------------------------------------------------------------------------------- hooks
    def register_op(self, stage: str, op: Callable) -> None:
        """Adds ``op`` to ``stage`` (called in registration order).

        - ``batch_process(batch)``: right after collection, before :meth:`prepare`;
        - ``pre_optim_steps()``: before the minibatch steps of a batch;
        - ``post_optim(trainer, losses, adversary_turn)``: after each minibatch's optimiser steps,
          with that minibatch's loss outputs and whether the adversary stepped (a KL controller);
        - ``pre_steps_log(trainer) -> dict | None``: metrics to add (evaluation);
        - ``post_steps_log(trainer, metrics)``: sees the batch's metrics (logging);
        - ``post_steps(trainer)``: last, once per batch (checkpoints, progress bar).

        An op with a ``close()`` method is closed by :meth:`close`.
        """
        if stage not in self._hooks:
            raise ValueError(f"unknown stage {stage!r}; expected one of {STAGES}")
        self._hooks[stage].append(op)

    @property
    def limit(self) -> int:
        """The frame count this call of :meth:`train` stops at."""
        return min(self.stop_after_frames or self.total_frames, self.total_frames)

    @property
    def finishing(self) -> bool:
        """Whether the batch just processed is the last one (hooks use it for final evaluations)."""
        return self.frames >= self.limit or self.stop_signal is not None

    # ------------------------------------------------------------------------------- stages
    def collect(self) -> TensorDictBase:
        """Takes the next batch from the collector; counts frames, iterations and finished episodes."""
        if self._data_iter is None:
            self._data_iter = iter(self.collector)
        batch = next(self._data_iter).to(self.device)  # a no-op unless collection ran elsewhere
        self.frames += batch.numel()
        self.iteration += 1
        self.metrics = {}
        done = batch["next", "done"]
        if done.any():
            finished = batch["next", "episode_reward"][done]
            self.recent_returns = (self.recent_returns + finished.tolist())[-100:]
            self.metrics["train/episode_return"] = float(finished.mean())
            self.metrics["train/episode_length"] = float(batch["next", "step_count"][done].float().mean())
        for op in self._hooks["batch_process"]:
            op(batch)
        return batch

    def prepare(self, batch: TensorDictBase, *, scale_rewards: bool = True, estimate: bool = True) -> TensorDictBase:
        """Sets the agent's learning rate, scales rewards, and writes advantages and value targets.

        ``scale_rewards=False`` and ``estimate=False`` leave out the reward scaler and the value
        estimator: a seed group runs them for all its seeds at once
        (:meth:`~torchrl_tg.training.seeds.SeedGroupTrainer.prepare`).
        """
        if self.lr_schedule is not None:
            lr = self.lr_schedule(self.iteration)
            for g in self.optimizers["agent"].param_groups:
                g["lr"] = lr
        if self.reward_scaler is not None and scale_rewards:
            batch["next", "reward"] = self.reward_scaler.scale(batch["next", "reward"], batch["next", "done"])
        if estimate:
            with torch.no_grad():
                self.loss.value_estimator(batch)
        return batch

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """Epochs of shuffled minibatch steps for both players; returns the mean of each scalar output.

        Raises:
            NonFiniteError: a loss, the agent's gradient norm or a parameter is not finite.
        """
        for op in self._hooks["pre_optim_steps"]:
            op()
        if self.alternation == "strict" and self.schedule.adversary:
            return self._update_strict(batch)
        schedule, optimizers = self.schedule, self.optimizers
        extra_steps = schedule.extra_adversary_steps
        means = _MetricMeans()
        n_updates = 0
        for data, idx in self._minibatches(batch):
            adversary_turn = schedule.adversary_turn(n_updates)
            out = self.updater.losses(data, idx, with_adversary=adversary_turn)
            for opt in optimizers.values():
                opt.zero_grad(set_to_none=True)
            # one backward for both players: their graphs are disjoint (tests/test_tg_loss.py)
            sum(v for k, v in out.items() if k.startswith("loss_")).backward()
            self._clip_agent_grad(means)
            optimizers["agent"].step()
            if adversary_turn:
                optimizers["adversary"].step()
                for _extra in range(extra_steps):
                    optimizers["adversary"].zero_grad(set_to_none=True)
                    self.updater.adversary_loss(data, idx).backward()
                    optimizers["adversary"].step()
            n_updates += 1
            self._record(means, out, adversary_turn)
        return self._finish_update(batch, means)

    def _minibatches(self, batch: TensorDictBase):
        """Yields ``(data, idx)``: ``num_epochs`` shuffled passes over ``batch`` in minibatches.

        ``data`` is the updater's view of the flattened batch, gathered when the first minibatch is
        asked for; with ``refresh_estimates_every="epoch"`` the estimates are rerun (and ``data``
        gathered again) before every epoch after the first.
        """
        flat = batch.reshape(-1)
        data = self.updater.gather(flat)
        for epoch in range(self.num_epochs):
            if epoch > 0 and self.refresh_estimates_every == "epoch":
                self.refresh_estimates(batch)
                flat = batch.reshape(-1)
                data = self.updater.gather(flat)
            perm = torch.randperm(flat.numel(), device=flat.device)
            for start in range(0, flat.numel(), self.minibatch_size):
                yield data, perm[start : start + self.minibatch_size]

    def _clip_agent_grad(self, means: _MetricMeans) -> None:
        """Clips the agent's gradient norm at ``max_grad_norm`` (if set) and records the norm."""
        if self.max_grad_norm is not None:
            means.add_grad_norm(
                torch.nn.utils.clip_grad_norm_(self._agent_params, self.max_grad_norm, foreach=True)
            )

    def _record(self, means: _MetricMeans, out: dict[str, torch.Tensor], adversary_turn: bool) -> None:
        """Adds a step's scalar outputs to ``means`` and runs the ``post_optim`` hooks."""
        means.add(out)
        for op in self._hooks["post_optim"]:
            op(self, out, adversary_turn)

    def _finish_update(self, batch: TensorDictBase, means: _MetricMeans) -> dict[str, float]:
        """Updates the observation statistics from ``batch``; returns the checked means."""
        if self.observation_normalizer is not None:
            obs = batch["observation"]
            self.observation_normalizer.update(obs.reshape(-1, obs.shape[-1]))
        result = means.result()
        self._check_finite(result)
        return result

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

    def _update_strict(self, batch: TensorDictBase) -> dict[str, float]:
        """Strict alternation: the adversary's epochs (agent frozen), new estimates, the agent's epochs."""
        schedule, optimizers = self.schedule, self.optimizers
        means = _MetricMeans()
        # the adversary's turn: the agent is frozen (its optimiser does not step)
        for n_adv, (data, idx) in enumerate(self._minibatches(batch)):
            if not schedule.adversary_turn(n_adv):
                continue
            for step in range(schedule.steps_per_round):
                optimizers["adversary"].zero_grad(set_to_none=True)
                out = self.updater.adversary_losses(data, idx)
                out["loss_adversary"].backward()
                optimizers["adversary"].step()
                if step == 0:
                    self._record(means, out, True)
        # the agent's turn, on estimates under the updated adversary; the adversary is frozen
        self.refresh_estimates(batch)
        for data, idx in self._minibatches(batch):
            out = self.updater.losses(data, idx, with_adversary=False)
            for k in ADVERSARY_METRICS:  # the loss module computes them anyway; not this turn's
                out.pop(k, None)
            optimizers["agent"].zero_grad(set_to_none=True)
            sum(v for k, v in out.items() if k.startswith("loss_")).backward()
            self._clip_agent_grad(means)
            optimizers["agent"].step()
            self._record(means, out, False)
        return self._finish_update(batch, means)

    def _check_finite(self, means: dict[str, float]) -> None:
        where = f"at frame {self.frames} (iteration {self.iteration})"
        for k, v in means.items():
            if (k.startswith("loss_") or k == "grad_norm") and not math.isfinite(v):
                raise NonFiniteError(
                    f"non-finite {k} ({v}) {where}; stopped before checkpointing this batch, so the "
                    "last checkpoint is the last good state (lower the learning rates or check the inputs)"
                )
        flat = torch.cat([p.detach().reshape(-1) for p in self._all_params])
        if not bool(torch.isfinite(flat).all()):
            raise NonFiniteError(
                f"non-finite parameter values {where}; stopped before checkpointing this batch, so the "
                "last checkpoint is the last good state"
            )

    def step(self) -> dict[str, float]:
        """One batch: collect, prepare, update, refresh the collector's weights, run the hooks."""
        from torchrl import timeit

        with timeit("collect"):
            batch = self.collect()
        with timeit("update"):
            self.prepare(batch)
            losses = self.update(batch)
        self.collector.update_policy_weights_()
        times = timeit.todict(percall=False)
        return self.finish_step(batch, losses, times.get("collect", 0.0), times.get("update", 0.0))

    def finish_step(self, batch: TensorDictBase, losses: dict[str, float], collect_s: float, update_s: float,
                    *, extra: dict[str, float] | None = None) -> dict[str, float]:
        """The end of :meth:`step`: the batch's metrics, then the log and ``post_steps`` hooks.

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
        for op in self._hooks["pre_steps_log"]:
            metrics.update(op(self) or {})
        for op in self._hooks["post_steps_log"]:
            op(self, metrics)
        for op in self._hooks["post_steps"]:
            op(self)
        return metrics

    def save(self) -> None:
        """Writes a checkpoint through ``save_fn`` (set by :func:`run`; no-op when unset)."""
        if self.save_fn is not None:
            self.save_fn(self)

    def train(self) -> None:
        """Steps until ``total_frames`` (or ``stop_after_frames``, or a pre-emption signal), then saves.

        A :data:`PREEMPTION_SIGNALS` signal ends the current batch, writes a checkpoint, calls
        :attr:`preempt_fn` and returns with :attr:`stop_signal` set; if another handler was installed
        for that signal before (submitit's requeue handler), it is called last.
        """
        from torchrl import timeit

        previous = self._install_signal_handlers()
        try:
            timeit.erase()
            while self.frames < self.limit and self.stop_signal is None:
                self.step()
            self.save()
            if self.stop_signal is not None and self.preempt_fn is not None:
                self.preempt_fn(self)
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

        return {sig: signal.signal(sig, handler) for sig in PREEMPTION_SIGNALS}

    def close(self) -> None:
        """Shuts the collector down and closes every hook that has a ``close()``."""
        self.collector.shutdown()
        for ops in self._hooks.values():
            for op in ops:
                if callable(getattr(op, "close", None)):
                    op.close()


# --------------------------------------------------------------------------------------- hooks
class EvaluationHook:
    """``pre_steps_log`` hook: deterministic evaluation every ``interval`` frames and on the last batch.

    Args:
        env: the evaluation env (closed by :meth:`close`).
        policy: the actor evaluated.

    Keyword Args:
        interval (int): frames between evaluations.
        episodes (int): episodes per evaluation.
        max_steps (int): step limit per episode.
        frames (int): frames already done (a resumed run).
    """

    def __init__(self, env: Any, policy: torch.nn.Module, *, interval: int, episodes: int, max_steps: int,
                 frames: int = 0) -> None:
        self.env, self.policy = env, policy
        self.interval, self.episodes, self.max_steps = interval, episodes, max_steps
        self.next_at = (frames // interval + 1) * interval
        self.last: dict[str, float] = {}

    def __call__(self, trainer: Trainer) -> dict[str, float] | None:
        from torchrl import timeit

        from torchrl_tg.training.episodes import evaluate_policy

        if trainer.frames < self.next_at and trainer.frames < trainer.limit:
            return None
        with timeit("eval"):
            self.last = evaluate_policy(self.env, self.policy, episodes=self.episodes, max_steps=self.max_steps)
        if trainer.frames >= self.next_at:
            self.next_at += self.interval
        return {f"eval/{k}": v for k, v in self.last.items()}

    def close(self) -> None:
        self.env.close()


class LoggerHook:
    """``post_steps_log`` hook: writes the batch's metrics to a TorchRL logger every ``interval`` batches.

    Non-finite values are written as they are (a diverging metric must show, not vanish).
    """

    def __init__(self, logger: Any, *, interval: int = 1) -> None:
        self.logger, self.interval = logger, interval

    def __call__(self, trainer: Trainer, metrics: dict[str, float]) -> None:
        if trainer.iteration % self.interval:
            return
        for k, v in metrics.items():
            if v is not None:
                self.logger.log_scalar(k, float(v), step=trainer.frames)

    def close(self) -> None:
        """Finishes the logger's run where it has one (a wandb run; CSV files need nothing), so a
        run's wandb record is complete when training ends, not when the process exits."""
        finish = getattr(getattr(self.logger, "experiment", None), "finish", None)
        if callable(finish):
            finish()


class CheckpointHook:
    """``post_steps`` hook: :meth:`Trainer.save` every ``interval`` frames."""

    def __init__(self, interval: int, *, frames: int = 0) -> None:
        self.interval = interval
        self.next_at = (frames // interval + 1) * interval

    def __call__(self, trainer: Trainer) -> None:
        if trainer.frames >= self.next_at:
            trainer.save()
            self.next_at += self.interval


class ProgressBarHook:
    """``post_steps`` hook: a tqdm bar with frames/s and the mean of the last 100 training returns."""

    def __init__(self, total: int, *, initial: int = 0, disable: bool = False) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, initial=initial, unit="frames", dynamic_ncols=True, disable=disable,
                        file=sys.stdout)
        self._last = initial

    def __call__(self, trainer: Trainer) -> None:
        self.bar.update(trainer.frames - self._last)
        self._last = trainer.frames
        r = trainer.recent_returns
        self.bar.set_postfix(fps=f"{trainer.metrics.get('time/fps', 0.0):.0f}",
                             ret=f"{(sum(r) / len(r)) if r else float('nan'):.1f}")

    def close(self) -> None:
        self.bar.close()


# ------------------------------------------------------------------------------- from a config
def from_config(cfg: Any, output_dir: str | os.PathLike, *, payload: dict | None = None) -> tuple[Trainer, Any]:
    """Builds the :class:`Trainer` of a Hydra training config, with its hooks, and the run's models.

    The graph is built in the order env -> models -> loss (+ fused objective) -> optimisers ->
    (checkpoint restored) -> collector -> evaluation env -> logger, which fixes the order of the
    random draws (so a seed gives the same numbers as every earlier version of this loop).

    Args:
        cfg: a validated training config (:func:`~torchrl_tg.training.config.compose_config`).
        output_dir: where logs and checkpoints go.

    Keyword Args:
        payload: a loaded checkpoint to resume from (:func:`~torchrl_tg.training.checkpoint.load_checkpoint`).

    Returns:
        ``(trainer, models)``.
    """
    from omegaconf import OmegaConf

    from torchrl_tg.training import checkpoint as ckpt
    from torchrl_tg.training.config import ConfigError, method_label
    from torchrl_tg.training.factories import (
        make_collector,
        make_env,
        make_fused_objective,
        make_logger,
        make_loss,
        make_models,
        make_optimizers,
    )

    output_dir = Path(output_dir)
    plain_cfg = OmegaConf.to_container(cfg, resolve=True)
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device: cuda requested but torch.cuda.is_available() is False")
    algo, adv_cfg, col = cfg.algo, cfg.adversary, cfg.collector
    run_name = cfg.run_name or f"{method_label(cfg)}_{cfg.env.name}_s{cfg.seed}"

    proof_env = make_env(cfg.env, seed=cfg.seed)
    n_envs = col.num_envs * col.num_workers
    models = make_models(algo, adv_cfg, cfg.env, proof_env, device=device,
                         env_batch_shape=(n_envs,) if n_envs > 1 else ())
    proof_env.close()
    loss = make_loss(algo, adv_cfg, models)
    # built on the trainer's own loss, so its beta buffer (the KL budget) reaches the fused path
    updater = FusedUpdater(make_fused_objective(algo, adv_cfg, models, loss=loss)) if algo.fused_update else None
    optimizers = make_optimizers(cfg.optim, adv_cfg, models)
    tg = models.adversary is not None
    frames, iteration = 0, 0
    if payload is not None:
        if tg and adv_cfg.kl_target is not None and "beta" in payload.get("extra", {}):
            loss.beta.copy_(torch.as_tensor(payload["extra"]["beta"], dtype=loss.beta.dtype))
        models.load_state_dict(payload["models"])
        for k, opt in optimizers.items():
            opt.load_state_dict(payload["optimizers"][k])
        frames, iteration = payload["frames"], payload["iteration"]
    adversarial = models.adversary is not None and adv_cfg.collection == "adversarial"
    collector = make_collector(
        col, cfg.env, models.actor, seed=cfg.seed, total_frames=col.total_frames - frames, device=device,
        noise_source=models.adversary.noise_source() if adversarial else None,
    )
    if payload is not None:
        ckpt.restore_collector_state(collector, payload)
        torch.set_rng_state(payload["torch_rng"])
    eval_env = make_env(cfg.env, seed=cfg.seed + 10_000)  # always the nominal training noise
    logger = make_logger(cfg.logger, run_name=run_name, log_dir=str(output_dir), config=plain_cfg)

    num_batches = col.total_frames // col.frames_per_batch
    base_lr = cfg.optim.lr
    trainer = Trainer(
        collector, loss, optimizers,
        total_frames=col.total_frames,
        num_epochs=algo.num_epochs,
        minibatch_size=col.frames_per_batch // algo.num_minibatches,
        updater=updater,
        schedule=PlayerSchedule(adversary=models.adversary is not None, update_every=adv_cfg.update_every,
                                steps_per_round=adv_cfg.steps_per_round),
        reward_scaler=models.reward_scaler,
        observation_normalizer=models.normalizer if algo.normalize_observations else None,
        max_grad_norm=cfg.optim.max_grad_norm,
        lr_schedule=(lambda it: (1.0 - (it - 1) / num_batches) * base_lr) if cfg.optim.anneal_lr else None,
        frames=frames, iteration=iteration,
        stop_after_frames=cfg.stop_after_frames,
        device=device,
        refresh_estimates=adv_cfg.estimate_refresh if tg else "batch",
        alternation=adv_cfg.alternation if tg else "simultaneous",
    )
    ckpt_path = output_dir / "checkpoints" / "last.pt"
    kl_budget = tg and adv_cfg.kl_target is not None

    def save(t: Trainer) -> None:
        ckpt.save_checkpoint(
            ckpt_path, config=plain_cfg, models_state=models.state_dict(), optimizers=t.optimizers,
            frames=t.frames, iteration=t.iteration, collector=t.collector,
            **({"extra": {"beta": float(loss.beta)}} if kl_budget else {}),
        )
        if cfg.get("keep_checkpoints", False):  # the policy along training (torchrl_tg.evaluation.runs)
            r = t.recent_returns
            kept = ckpt_path.parent / "history" / f"frames_{t.frames:012d}.pt"
            kept.parent.mkdir(parents=True, exist_ok=True)
            torch.save({"format_version": ckpt.FORMAT_VERSION, "config": plain_cfg, "models": models.state_dict(),
                        "frames": int(t.frames), "iteration": int(t.iteration),
                        "extra": {"train_return_last100": (sum(r) / len(r)) if r else None}}, kept)

    trainer.save_fn = save
    trainer.checkpoint_path = ckpt_path
    trainer.register_op("pre_steps_log", EvaluationHook(
        eval_env, models.actor, interval=cfg.eval.interval, episodes=cfg.eval.episodes,
        max_steps=cfg.eval.max_steps, frames=frames))
    if logger is not None:
        trainer.register_op("post_steps_log", LoggerHook(logger, interval=cfg.logger.log_interval))
    if tg:
        _register_adversary_hooks(trainer, cfg, models, loss)
    trainer.register_op("post_steps", CheckpointHook(cfg.checkpoint_interval, frames=frames))
    trainer.register_op("post_steps", ProgressBarHook(col.total_frames, initial=frames,
                                                      disable=not cfg.logger.progress_bar))
    return trainer, models


def _register_adversary_hooks(trainer: Trainer, cfg: Any, models: Any, loss: torch.nn.Module) -> None:
    """The KL budget (``adversary.kl_target``: a ``post_optim`` dual-ascent controller on
    ``loss.beta``) and the ``adversary/`` size diagnostics with the low-ESS warning."""
    from torchrl_tg.objectives.kl_budget import KLBudgetController, kl_budget_target
    from torchrl_tg.training.adversary_hooks import AdversaryDiagnosticsHook

    adv_cfg = cfg.adversary
    if adv_cfg.kl_target is not None:
        target = kl_budget_target(adv_cfg.kl_target, per_dim=adv_cfg.kl_per_dim,
                                  velocity_dim=models.adversary.velocity_dim)
        trainer.register_op("post_optim", KLBudgetController(
            loss.beta, kl_target=target, lr=adv_cfg.kl_lr, beta_min=adv_cfg.beta_min, beta_max=adv_cfg.beta_max))
    estimator = loss.value_estimator
    AdversaryDiagnosticsHook(
        models.adversary, beta=loss.beta, gamma=float(estimator.gamma),
        lmbda=1.0 if getattr(estimator, "monte_carlo", False) else float(estimator.lmbda),
        ratio_clip=adv_cfg.ratio_clip, collection=adv_cfg.collection, ess_warning=adv_cfg.ess_warning,
    ).register(trainer)


def code_commit() -> str | None:
    """``git rev-parse HEAD`` of the checkout this package runs from, or ``None`` (not a git checkout)."""
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip() or None) if out.returncode == 0 else None


def finish_run(trainer: Trainer, plain_cfg: dict, output_dir: Path, marker: Path) -> dict[str, Any]:
    """The summary of a trained run; writes ``summary.json`` unless the run was pre-empted.

    The status is ``"preempted"`` (a signal stopped it: ``marker`` stays for the requeued job),
    ``"complete"`` or ``"stopped"`` (``stop_after_frames``; ``marker`` is removed).
    """
    evaluation = next((op for op in trainer._hooks["pre_steps_log"] if isinstance(op, EvaluationHook)), None)
    if trainer.stop_signal is not None:
        status = "preempted"
    else:
        status = "complete" if trainer.frames >= trainer.total_frames else "stopped"
        marker.unlink(missing_ok=True)
    r = trainer.recent_returns
    summary = {
        "config": plain_cfg,
        "status": status,
        "frames": trainer.frames,
        "iterations": trainer.iteration,
        "final_eval": evaluation.last if evaluation is not None else {},
        "train_return_last100": (sum(r) / len(r)) if r else None,
        "checkpoint": str(trainer.checkpoint_path),
        "output_dir": str(output_dir),
        "commit": code_commit(),
    }
    if status != "preempted":
        (output_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def run(cfg: Any, output_dir: str | os.PathLike) -> dict[str, Any]:
    """Trains the run described by ``cfg`` and writes its outputs under ``output_dir``.

    ``output_dir`` gets ``logs/`` (CSV or wandb), ``checkpoints/last.pt`` and, when the run is
    complete, ``summary.json``. With ``cfg.resume`` set, the run continues from that checkpoint (its
    config must agree with ``cfg``, see :func:`~torchrl_tg.training.checkpoint.load_checkpoint`). A
    run stopped by a pre-emption signal leaves a ``PREEMPTED`` marker; running the same config into
    the same ``output_dir`` again (a requeued job) resumes from its checkpoint.

    Returns:
        The summary (also written to ``summary.json``); ``summary["status"]`` is ``"complete"``,
        ``"stopped"`` (``stop_after_frames``) or ``"preempted"``.
    """
    from omegaconf import OmegaConf

    from torchrl_tg.training import checkpoint as ckpt
    from torchrl_tg.training.config import ConfigError, validate_config

    validate_config(cfg)  # clear errors naming the field, before any env is built
    if int(cfg.get("num_seeds", 1)) > 1:
        raise ConfigError(
            f"num_seeds={cfg.num_seeds}: a seed group is trained by torchrl_tg.training.seeds.run_seeds "
            "(train.py calls it); run() trains one seed"
        )
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    plain_cfg = OmegaConf.to_container(cfg, resolve=True)
    marker = output_dir / PREEMPTED_MARKER
    resume = cfg.resume
    if resume is None and marker.is_file():
        resume = output_dir  # a requeued job: continue where the signal stopped it
    payload = ckpt.load_checkpoint(resume, config=plain_cfg) if resume is not None else None

    trainer, models = from_config(cfg, output_dir, payload=payload)
    trainer.preempt_fn = lambda t: marker.write_text(json.dumps({"signal": int(t.stop_signal), "frames": t.frames}))
    try:
        trainer.train()
    finally:
        trainer.close()
    return finish_run(trainer, plain_cfg, output_dir, marker)
