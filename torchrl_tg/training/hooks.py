"""The loop's everyday hooks: evaluation, logging, checkpoints and a progress bar.

Each is registered on a :class:`~torchrl_tg.training.trainer.Trainer` stage by
:func:`~torchrl_tg.training.build.from_config` (``examples/tg_ppo_trainer.py`` registers them by
hand); the adversary's hooks are in :mod:`torchrl_tg.training.adversary_hooks`.
"""

from __future__ import annotations

import sys
from typing import Any

import torch


class EvaluationHook:
    """``add_metrics`` hook: deterministic evaluation every ``interval`` frames and on the last batch.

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

    def __call__(self, trainer: Any) -> dict[str, float] | None:
        from torchrl import timeit

        from torchrl_tg.training.episodes import evaluate_policy

        if trainer.frames < self.next_at and trainer.frames < trainer.limit:
            return None
        with timeit("eval"):
            self.last = evaluate_policy(self.env, self.policy, episodes=self.episodes, max_steps=self.max_steps)
        if trainer.frames >= self.next_at:
            self.next_at += self.interval
        return {f"eval/{k}": v for k, v in self.last.items()}

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint keeps so that a resumed run evaluates as the uninterrupted one: the
        evaluation env's snapshot (simulator, its RNG, the noise generators) and the last result."""
        from torchrl_tg.envs.snapshot import env_snapshot

        return {"env": env_snapshot(self.env), "last": dict(self.last)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores :meth:`state_dict`'s output."""
        from torchrl_tg.envs.snapshot import restore_env_snapshot

        restore_env_snapshot(self.env, state["env"])
        self.last = dict(state["last"])

    def close(self) -> None:
        self.env.close()


class LoggerHook:
    """``log`` hook: writes the batch's metrics to a TorchRL logger every ``interval`` batches.

    Non-finite values are written as they are (a diverging metric must show, not vanish).
    """

    def __init__(self, logger: Any, *, interval: int = 1) -> None:
        self.logger, self.interval = logger, interval

    def __call__(self, trainer: Any, metrics: dict[str, float]) -> None:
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
    """``after_batch`` hook: :meth:`~torchrl_tg.training.trainer.Trainer.save` every ``interval`` frames."""

    def __init__(self, interval: int, *, frames: int = 0) -> None:
        self.interval = interval
        self.next_at = (frames // interval + 1) * interval

    def __call__(self, trainer: Any) -> None:
        if trainer.frames >= self.next_at:
            trainer.save()
            self.next_at += self.interval


class ProgressBarHook:
    """``after_batch`` hook: a tqdm bar with frames/s and the mean of the last 100 training returns."""

    def __init__(self, total: int, *, initial: int = 0, disable: bool = False) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, initial=initial, unit="frames", dynamic_ncols=True, disable=disable,
                        file=sys.stdout)
        self._last = initial

    def __call__(self, trainer: Any) -> None:
        self.bar.update(trainer.frames - self._last)
        self._last = trainer.frames
        r = trainer.recent_returns
        self.bar.set_postfix(fps=f"{trainer.metrics.get('time/fps', 0.0):.0f}",
                             ret=f"{(sum(r) / len(r)) if r else float('nan'):.1f}")

    def close(self) -> None:
        self.bar.close()
