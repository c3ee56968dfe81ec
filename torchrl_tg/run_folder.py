"""The layout of a run's folder and of a seed group's folder: every file name, in one place.

A single run (``train.py``, :func:`torchrl_tg.training.job.run`) writes::

    <run>/
      logs/<run name>/scalars/*.csv   CSV logger (one file per metric)
      logs/<run name>/events.out.*    TensorBoard event file (``logger=tensorboard``)
      mlruns/                         MLflow's file store (``logger=mlflow`` without $MLFLOW_TRACKING_URI)
      wandb/                          wandb's own folder (``logger=wandb``: offline-run-*/)
      videos/*.mp4                    recorded episodes (``torchrl-tg-record``)
      checkpoints/last.pt             the resumable state (models, optimisers, collector, RNG)
      checkpoints/previous.pt         the one before it (a seed group's members: a kill between two
                                      members' saves is undone from it)
      checkpoints/history/*.pt        policies along training (``keep_checkpoints=true``)
      summary.json                    written when the run stops without a signal
      PREEMPTED                       a signal stopped it; the same command resumes it
      wandb_run.json                  the wandb run's id and files (``logger=wandb``)
      .hydra/                         Hydra's record of the command (when run by ``train.py``)

A seed group (``num_seeds=S``) writes one such folder per seed, ``<group>/s<seed>/``, beside
``seed_group.json`` (the seeds, their folders and statuses, the group's config).

Nothing here touches the disk except :meth:`RunFolder.is_run` and :meth:`RunFolder.is_group`;
readers (evaluation, summaries) and writers (the trainer, checkpoints, loggers) take their paths
from this module so a name is spelt once.

Examples:
    >>> from pathlib import Path
    >>> f = RunFolder("outputs/r")
    >>> f.checkpoint.relative_to(f.path).as_posix(), f.summary.name
    ('checkpoints/last.pt', 'summary.json')
    >>> RunFolder("outputs/g").seed(3).path.as_posix()
    'outputs/g/s3'
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

__all__ = ["RunFolder", "seed_dirname"]

CHECKPOINTS_DIR = "checkpoints"
CHECKPOINT_FILE = "last.pt"
PREVIOUS_CHECKPOINT_FILE = "previous.pt"
HISTORY_DIR = "history"
SUMMARY_FILE = "summary.json"
PREEMPTED_FILE = "PREEMPTED"
GROUP_INDEX_FILE = "seed_group.json"
WANDB_RUN_FILE = "wandb_run.json"
LOGS_DIR = "logs"
WANDB_DIR = "wandb"
MLRUNS_DIR = "mlruns"
VIDEOS_DIR = "videos"
HYDRA_DIR = ".hydra"


def seed_dirname(seed: int) -> str:
    """The folder of one seed inside a group's folder.

    Examples:
        >>> seed_dirname(7)
        's7'
    """
    return f"s{int(seed)}"


@dataclass(frozen=True)
class RunFolder:
    """The paths of one run's (or one group's) folder.

    Args:
        path: the folder.
    """

    path: Path

    def __init__(self, path: str | os.PathLike) -> None:
        object.__setattr__(self, "path", Path(path))

    @property
    def checkpoints(self) -> Path:
        return self.path / CHECKPOINTS_DIR

    @property
    def checkpoint(self) -> Path:
        """``checkpoints/last.pt``: what a resume reads."""
        return self.checkpoints / CHECKPOINT_FILE

    @property
    def previous_checkpoint(self) -> Path:
        """``checkpoints/previous.pt``: the checkpoint ``last.pt`` replaced (seed-group members)."""
        return self.checkpoints / PREVIOUS_CHECKPOINT_FILE

    @property
    def history(self) -> Path:
        """``checkpoints/history/``: the policies kept along training."""
        return self.checkpoints / HISTORY_DIR

    def history_checkpoint(self, frames: int) -> Path:
        """The kept policy at ``frames`` (names sort by frame)."""
        return self.history / f"frames_{int(frames):012d}.pt"

    @property
    def summary(self) -> Path:
        return self.path / SUMMARY_FILE

    @property
    def preempted(self) -> Path:
        """The marker a pre-emption signal leaves; its presence makes a rerun resume."""
        return self.path / PREEMPTED_FILE

    @property
    def group_index(self) -> Path:
        return self.path / GROUP_INDEX_FILE

    @property
    def wandb_run(self) -> Path:
        return self.path / WANDB_RUN_FILE

    @property
    def logs(self) -> Path:
        return self.path / LOGS_DIR

    @property
    def wandb_dir(self) -> Path:
        """``wandb/``: where wandb writes the run (its ``save_dir`` is the run folder)."""
        return self.path / WANDB_DIR

    @property
    def mlruns(self) -> Path:
        """``mlruns/``: MLflow's file store (``logger=mlflow``, unless ``$MLFLOW_TRACKING_URI`` is set)."""
        return self.path / MLRUNS_DIR

    @property
    def videos(self) -> Path:
        """``videos/``: episodes recorded from the run's policy (``torchrl-tg-record``)."""
        return self.path / VIDEOS_DIR

    @property
    def hydra(self) -> Path:
        return self.path / HYDRA_DIR

    def seed(self, seed: int) -> RunFolder:
        """The folder of seed ``seed`` of the group in this folder."""
        return RunFolder(self.path / seed_dirname(seed))

    def is_group(self) -> bool:
        """Whether this folder holds a seed group (it is then never a run itself)."""
        return self.group_index.is_file()

    def is_run(self) -> bool:
        """Whether this folder looks like a run's: a checkpoint folder, a summary or Hydra's record."""
        return self.checkpoints.is_dir() or self.summary.is_file() or self.hydra.is_dir()

    @classmethod
    def of_checkpoint(cls, checkpoint: str | os.PathLike) -> RunFolder:
        """The run folder a checkpoint file belongs to (``<run>/checkpoints/[history/]x.pt``)."""
        p = Path(checkpoint).parent
        if p.name == HISTORY_DIR and p.parent.name == CHECKPOINTS_DIR:
            return cls(p.parent.parent)
        return cls(p.parent if p.name == CHECKPOINTS_DIR else p)
