"""Runs a training job: one run or a seed group, into its folder, and what the folder says at the end.

:func:`run` is what ``train.py`` calls: it validates the config, continues the run whose
checkpoint the folder holds (or refuses a different config), trains (:meth:`~torchrl_tg.training.trainer.Trainer.train`)
and writes ``summary.json`` per run and ``seed_group.json`` per group (the layout is
:mod:`torchrl_tg.run_folder`'s).
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
from pathlib import Path
from typing import Any

from torchrl_tg.run_folder import RunFolder, seed_dirname
from torchrl_tg.training.hooks import EvaluationHook
from torchrl_tg.training.trainer import Trainer

__all__ = ["code_commit", "discard_failed", "finish_run", "holds_run", "record_command", "run", "written_outputs"]


def code_commit() -> str | None:
    """``git rev-parse HEAD`` of the checkout this package runs from, or ``None`` (not a git checkout)."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip() or None) if out.returncode == 0 else None


def finish_run(trainer: Trainer, plain_cfg: dict, output_dir: str | os.PathLike, *,
               commit: str | None = None) -> dict[str, Any]:
    """The summary of a trained run; writes ``summary.json`` unless the run was pre-empted.

    ``commit`` is the code's commit when this segment of training started (read then: the
    checkout may move on while a long run trains); default: read now.

    The status is ``"preempted"`` (a signal stopped it: the ``PREEMPTED`` marker stays for the
    requeued job), ``"complete"`` or ``"stopped"`` (``stop_after_frames``; the marker is removed).
    """
    folder = RunFolder(output_dir)
    evaluation = next((op for op in trainer.hooks("add_metrics") if isinstance(op, EvaluationHook)), None)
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
        "budget_extensions": list(getattr(trainer, "budget_extensions", [])),
        "commit": commit if commit is not None else code_commit(),
    }
    if status != "preempted":
        folder.summary.write_text(json.dumps(summary, indent=2))
    return summary


def written_outputs(output_dir: str | os.PathLike) -> dict[str, list[Path]]:
    """The outputs a run (or group) folder holds, for a program to print: ``{"summary": [...],
    "logs": [...]}``, each path one that exists (a group: its ``seed_group.json`` and each seed's
    summary and logs; wandb: ``wandb_run.json``, which names the wandb run and its folder, and the
    ``wandb/`` folder when wandb wrote there rather than to ``$WANDB_DIR``)."""
    folder = RunFolder(output_dir)
    runs = [folder.seed(s) for s in json.loads(folder.group_index.read_text())["seeds"]] if folder.is_group() else [folder]
    summaries = ([folder.group_index] if folder.is_group() else []) + [f.summary for f in runs]
    logs = [p for f in runs for p in (f.logs, f.mlruns, f.wandb_dir, f.wandb_run)]
    return {"summary": [p for p in summaries if p.is_file()], "logs": [p for p in logs if p.exists()]}


def holds_run(output_dir: str | os.PathLike) -> bool:
    """Whether ``output_dir`` holds a run or group to continue (a checkpoint, a summary or a group
    index): a command into any other folder starts a new run there."""
    folder = RunFolder(output_dir)
    return folder.checkpoint.is_file() or folder.summary.is_file() or folder.is_group()


def record_command(output_dir: str | os.PathLike, cfg: Any, hydra_cfg: Any, overrides: list[str]) -> None:
    """Writes Hydra's record of the command that starts a run (``.hydra/config.yaml``, ``hydra.yaml``,
    ``overrides.yaml``, as Hydra's ``output_subdir`` would); a continuation keeps the first one."""
    from omegaconf import OmegaConf

    record = RunFolder(output_dir).hydra
    record.mkdir(parents=True, exist_ok=True)
    OmegaConf.save(cfg, record / "config.yaml")
    OmegaConf.save(OmegaConf.create({"hydra": hydra_cfg}), record / "hydra.yaml")
    OmegaConf.save(OmegaConf.create(list(overrides)), record / "overrides.yaml")


def discard_failed(output_dir: str | os.PathLike, *, also: tuple[str, ...] = ()) -> bool:
    """Removes what a failed command wrote into a folder it started, if no checkpoint was written
    (nothing there could be continued): the run folder's own entries (:mod:`torchrl_tg.run_folder`
    names, and each seed's folder), the names in ``also`` (Hydra's job log), then the folder if
    empty. Other files are never touched. Returns whether the folder is gone.
    """
    import shutil

    folder = RunFolder(output_dir)
    if not folder.path.is_dir():
        return True
    runs = [folder] + [RunFolder(p) for p in folder.path.glob("s[0-9]*") if p.is_dir()]
    if any(f.checkpoint.is_file() for f in runs):
        return False
    for f in runs:
        for p in (f.hydra, f.logs, f.mlruns, f.wandb_dir, f.checkpoints):
            shutil.rmtree(p, ignore_errors=True)
        for p in (f.wandb_run, f.preempted, f.summary, f.group_index):
            p.unlink(missing_ok=True)
        if f is not folder:
            with contextlib.suppress(OSError):
                f.path.rmdir()
    for name in also:
        (folder.path / name).unlink(missing_ok=True)
    with contextlib.suppress(OSError):
        folder.path.rmdir()
    return not folder.path.exists()


def _same_folder(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    return Path(a).resolve() == Path(b).resolve()


def _resume_source(cfg: Any, folder: RunFolder, *, holds_run: bool) -> Path | None:
    """Where the run in ``folder`` continues from: its own checkpoint (whatever stopped it), else
    ``cfg.resume`` (another folder's checkpoint, continued into this one), else nowhere."""
    from torchrl_tg.training.checkpoint import CheckpointError

    if holds_run:
        if cfg.resume is not None and not _same_folder(_run_folder_of(cfg.resume), folder.path):
            raise CheckpointError(
                f"resume: {str(folder.path)!r} already holds a run; it continues from its own checkpoint, "
                f"not from resume={cfg.resume!r} (run that one in its own folder)")
        return folder.path
    return Path(cfg.resume) if cfg.resume is not None else None


def _run_folder_of(resume: str | os.PathLike) -> Path:
    p = Path(resume)
    return RunFolder.of_checkpoint(p).path if p.is_file() else p


def _finished(folder: RunFolder, frames: int, budget: int) -> dict[str, Any] | None:
    """The stored summary of a run that is complete at ``frames`` (``None`` if it is not)."""
    if frames < budget or not folder.summary.is_file():
        return None
    summary = json.loads(folder.summary.read_text())
    return summary if summary.get("status") == "complete" and summary.get("frames") == frames else None


def run(cfg: Any, output_dir: str | os.PathLike) -> dict[str, Any]:
    """Trains the run (or, with ``num_seeds > 1``, the seed group) of ``cfg`` into ``output_dir``.

    A run's folder is its identity. It gets ``logs/`` (CSV or wandb), ``checkpoints/last.pt`` and,
    when the run stops without a signal, ``summary.json``. Running into a folder that holds a
    checkpoint continues it, whatever stopped it (a pre-emption signal, SIGKILL, a lost node,
    ``stop_after_frames``), if ``cfg`` is that run's config (fields outside
    :data:`~torchrl_tg.training.checkpoint.RESUME_FREE_FIELDS` equal; else a one-line
    :class:`~torchrl_tg.training.checkpoint.CheckpointError`); a complete run returns its stored
    summary with ``"already_complete": True`` and trains nothing. ``extend_budget=true`` with a
    larger ``collector.total_frames`` trains a run on past its budget (recorded as
    ``budget_extensions`` in the checkpoint and the summary; a learning-rate annealing schedule then
    follows the new budget from the frame it was extended at).

    On every continuation the CSV logs are cut back to the checkpoint's frame
    (:func:`~torchrl_tg.training.checkpoint.truncate_logs`), so no row is logged twice. A wandb
    logger continues the same run (same id, ``wandb_run.json``); rows it logged past the checkpoint
    cannot be deleted from the offline run's files, so a wandb curve may hold the frames between the
    last checkpoint and a kill twice (the CSV logs, or ``logger=csv`` beside it, are exact).

    ``cfg.resume`` naming another folder's checkpoint continues that run into ``output_dir`` (a
    branch; ``train.py resume=<dir>`` instead runs in ``<dir>`` itself); a folder that already holds a
    run refuses it.

    A group (``num_seeds=S``) writes what S single runs would have written, one folder per seed
    (``<output_dir>/s<seed>/``), beside ``seed_group.json`` (seeds, folders, statuses, the group
    config: ``train.py resume=<dir>`` reads it); see :mod:`torchrl_tg.training.seeds`. Its seeds
    continue together from one frame count (:func:`~torchrl_tg.training.build.build_group`).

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
    commit = code_commit()  # the code that trains, before the checkout can move on
    folder = RunFolder(output_dir)
    group = int(cfg.get("num_seeds", 1)) > 1
    if group:
        check_seed_group_config(cfg)
    if not group:
        if folder.is_group():
            raise ckpt.CheckpointError(f"resume: {str(folder.path)!r} holds a seed group; run it with its num_seeds")
        plain_cfg = OmegaConf.to_container(cfg, resolve=True)
        source = _resume_source(cfg, folder, holds_run=folder.checkpoint.is_file())
        payload = ckpt.load_checkpoint(source, config=plain_cfg) if source is not None else None
        if payload is not None:
            done = _finished(folder, payload["frames"], int(cfg.collector.total_frames))
            if done is not None:
                return {**done, "already_complete": True}
        # rows past the checkpoint (or all rows of a run killed before its first one) go
        ckpt.truncate_logs(folder.logs, payload["frames"] if payload is not None else 0)
        folder.path.mkdir(parents=True, exist_ok=True)
        trainer, _models = from_config(cfg, folder.path, payload=payload)
        trainer.preempt_fn = lambda t: folder.preempted.write_text(
            json.dumps({"signal": int(t.stop_signal), "frames": t.frames}))
        _train(trainer)
        return finish_run(trainer, plain_cfg, folder.path, commit=commit)

    seeds = seed_list(cfg)
    plain_group = OmegaConf.to_container(cfg, resolve=True)
    plain_group["resume"] = None
    if folder.is_group():
        stored = json.loads(folder.group_index.read_text())
        frames = stored.get("frames_per_seed", 0)
        ckpt.check_same_run(stored["config"], plain_group, frames=frames,
                            where=f"seed group {str(folder.path)!r}")
        runs = [_finished(folder.seed(s), frames, int(cfg.collector.total_frames)) for s in seeds]
        if stored.get("status") == ["complete"] * len(seeds) and all(r is not None for r in runs):
            return {"status": "complete", "frames": frames, "seeds": seeds, "runs": runs,
                    "output_dir": str(folder.path), "already_complete": True}
    elif folder.checkpoint.is_file():
        raise ckpt.CheckpointError(f"resume: {str(folder.path)!r} holds a single run; run it without num_seeds")

    def write_index(status: Any, frames: int) -> None:
        index = {"seeds": seeds, "dirs": [seed_dirname(s) for s in seeds], "status": status,
                 "frames_per_seed": frames, "config": plain_group}
        folder.group_index.write_text(json.dumps(index, indent=2))

    folder.path.mkdir(parents=True, exist_ok=True)
    trainer, plains, dirs = build_group(cfg, folder.path)
    write_index("running", trainer.frames)
    _train(trainer)
    runs = [finish_run(t, p, d, commit=commit) for t, p, d in zip(trainer.members, plains, dirs)]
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
