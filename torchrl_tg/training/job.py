"""Runs a training job: one run or a seed group, into its folder, and what the folder says at the end.

:func:`run` is what ``train.py`` calls: it validates the config, resumes what the folder's
checkpoint or ``PREEMPTED`` marker says, trains (:meth:`~torchrl_tg.training.trainer.Trainer.train`)
and writes ``summary.json`` per run and ``seed_group.json`` per group (the layout is
:mod:`torchrl_tg.run_folder`'s).
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path
from typing import Any

from torchrl_tg.run_folder import RunFolder, seed_dirname
from torchrl_tg.training.hooks import EvaluationHook
from torchrl_tg.training.trainer import Trainer

__all__ = ["code_commit", "finish_run", "run"]


def code_commit() -> str | None:
    """``git rev-parse HEAD`` of the checkout this package runs from, or ``None`` (not a git checkout)."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip() or None) if out.returncode == 0 else None


def finish_run(trainer: Trainer, plain_cfg: dict, output_dir: str | os.PathLike) -> dict[str, Any]:
    """The summary of a trained run; writes ``summary.json`` unless the run was pre-empted.

    The status is ``"preempted"`` (a signal stopped it: the ``PREEMPTED`` marker stays for the
    requeued job), ``"complete"`` or ``"stopped"`` (``stop_after_frames``; the marker is removed).
    """
    folder = RunFolder(output_dir)
    evaluation = next((op for op in trainer.hooks("pre_steps_log") if isinstance(op, EvaluationHook)), None)
    if trainer.stop_signal is not None:
        status = "preempted"
    else:
        status = "complete" if trainer.frames >= trainer.total_frames else "stopped"
        folder.preempted.unlink(missing_ok=True)
    r = trainer.recent_returns
    summary = {
        "config": plain_cfg,
        "status": status,
        "frames": trainer.frames,
        "iterations": trainer.iteration,
        "final_eval": evaluation.last if evaluation is not None else {},
        "train_return_last100": (sum(r) / len(r)) if r else None,
        "checkpoint": str(trainer.checkpoint_path),
        "output_dir": str(folder.path),
        "commit": code_commit(),
    }
    if status != "preempted":
        folder.summary.write_text(json.dumps(summary, indent=2))
    return summary


def run(cfg: Any, output_dir: str | os.PathLike) -> dict[str, Any]:
    """Trains the run (or, with ``num_seeds > 1``, the seed group) of ``cfg`` into ``output_dir``.

    A run's folder gets ``logs/`` (CSV or wandb), ``checkpoints/last.pt`` and, when the run stops
    without a signal, ``summary.json``. With ``cfg.resume`` set, the run continues from that
    checkpoint (its config must agree with ``cfg``, see
    :func:`~torchrl_tg.training.checkpoint.load_checkpoint`). A run stopped by a pre-emption signal
    leaves a ``PREEMPTED`` marker; running the same config into the same ``output_dir`` again (a
    requeued job) resumes from its checkpoint.

    A group (``num_seeds=S``) writes what S single runs would have written, one folder per seed
    (``<output_dir>/s<seed>/``), beside ``seed_group.json`` (seeds, folders, statuses, the group
    config: ``train.py resume=<dir>`` reads it); see :mod:`torchrl_tg.training.seeds`.

    Returns:
        A single run: its summary (also written to ``summary.json``); ``summary["status"]`` is
        ``"complete"``, ``"stopped"`` (``stop_after_frames``) or ``"preempted"``. A group:
        ``{"status", "frames" (per seed), "seeds", "runs" (each seed's summary), "output_dir"}``,
        ``status`` ``"preempted"`` or ``"stopped"`` if any seed is, else ``"complete"``.
    """
    from omegaconf import OmegaConf

    from torchrl_tg.training import checkpoint as ckpt
    from torchrl_tg.training.build import build_group, from_config
    from torchrl_tg.training.config import validate_config
    from torchrl_tg.training.seeds import check_seed_group_config, seed_list

    validate_config(cfg)  # clear errors naming the field, before any env is built
    folder = RunFolder(output_dir)
    group = int(cfg.get("num_seeds", 1)) > 1
    if group:
        check_seed_group_config(cfg)
    folder.path.mkdir(parents=True, exist_ok=True)
    if not group:
        plain_cfg = OmegaConf.to_container(cfg, resolve=True)
        resume = cfg.resume
        if resume is None and folder.preempted.is_file():
            resume = folder.path  # a requeued job: continue where the signal stopped it
        payload = ckpt.load_checkpoint(resume, config=plain_cfg) if resume is not None else None
        trainer, _models = from_config(cfg, folder.path, payload=payload)
        trainer.preempt_fn = lambda t: folder.preempted.write_text(
            json.dumps({"signal": int(t.stop_signal), "frames": t.frames}))
        _train(trainer)
        return finish_run(trainer, plain_cfg, folder.path)

    seeds = seed_list(cfg)
    plain_group = OmegaConf.to_container(cfg, resolve=True)
    plain_group["resume"] = None

    def write_index(status: Any, frames: int) -> None:
        index = {"seeds": seeds, "dirs": [seed_dirname(s) for s in seeds], "status": status,
                 "frames_per_seed": frames, "config": plain_group}
        folder.group_index.write_text(json.dumps(index, indent=2))

    trainer, plains, dirs = build_group(cfg, folder.path)
    write_index("running", trainer.frames)
    _train(trainer)
    runs = [finish_run(t, p, d) for t, p, d in zip(trainer.members, plains, dirs)]
    statuses = [r["status"] for r in runs]
    status = next((s for s in ("preempted", "stopped") if s in statuses), "complete")
    write_index(statuses, trainer.frames)
    return {"status": status, "frames": trainer.frames, "seeds": seeds, "runs": runs,
            "output_dir": str(folder.path)}


def _train(trainer: Trainer) -> None:
    try:
        trainer.train()
    finally:
        trainer.close()
