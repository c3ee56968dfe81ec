"""Checkpoints that resume a run exactly, loaded with ``torch.load(weights_only=True)``.

A checkpoint holds the networks (policy, critic, adversary, normaliser and reward-scaler state),
the optimisers, the frame and iteration counters, the config, every RNG the run draws from
(torch's global generator and each ``NoisyVelocity`` generator) and a snapshot of the environments
themselves: the simulator state (MuJoCo's full integration state via ``mj_getState``; CartPole's
``state``), the simulator's ``np_random``, the ``TimeLimit`` step counters and the collector's carried
step tensordict. Resuming therefore continues mid-episode exactly where the run stopped, so a run
split in two ends with the same parameters as one uninterrupted run (tested).

TorchRL's own collector ``state_dict`` covers transforms' buffers but not the simulator, which is
why the snapshot is written: the env snapshot lives in :mod:`torchrl_tg.envs.snapshot`, the
collector state (which reads ``Collector._carrier``, a private attribute of torchrl 0.14) in
:mod:`torchrl_tg.collectors.state`; this module only assembles, saves and loads the payload.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

# the env snapshot and collector state live below training/ (re-exported here for callers)
from torchrl_tg.collectors.state import (  # noqa: F401
    collector_checkpoint_state,
    restore_collector_state,
)
from torchrl_tg.envs.snapshot import (  # noqa: F401
    env_snapshot,
    gym_env_state,
    restore_env_snapshot,
    set_gym_env_state,
)
from torchrl_tg.errors import CheckpointError  # noqa: F401

#: Config fields that must match between a checkpoint and the run that resumes it.
STRUCTURAL_FIELDS = (
    "env.id",
    "env.noise.distribution",
    "env.noise.std",
    "env.noise.velocity_indices",
    "algo.name",
    "algo.hidden_sizes",
    "algo.activation",
    "algo.normalize_observations",
    "algo.normalize_rewards",
    "adversary.num_sigma_points",
    "adversary.hidden_sizes",
    "adversary.ratio_mode",
    "collector.num_envs",
    "collector.num_workers",
    "collector.frames_per_batch",
)

FORMAT_VERSION = 1


def _get(cfg: dict, dotted: str) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def structural_signature(cfg: dict) -> dict[str, Any]:
    """The values of :data:`STRUCTURAL_FIELDS` in a plain-dict config (adversary fields only for tg_*)."""
    sig = {}
    for f in STRUCTURAL_FIELDS:
        if f.startswith("adversary.") and not str(_get(cfg, "algo.name")).startswith("tg_"):
            continue
        sig[f] = _get(cfg, f)
    return sig


# ----------------------------------------------------------------------------------- save/load
def save_checkpoint(
    path: str | os.PathLike,
    *,
    config: dict,
    models_state: dict,
    optimizers: dict[str, torch.optim.Optimizer],
    frames: int,
    iteration: int,
    collector=None,
    extra: dict | None = None,
) -> Path:
    """Writes a checkpoint atomically (temp file + rename) so a crash never leaves a torn file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "config": config,
        "signature": structural_signature(config),
        "models": models_state,
        "optimizers": {k: o.state_dict() for k, o in optimizers.items()},
        "frames": int(frames),
        "iteration": int(iteration),
        "torch_rng": torch.get_rng_state(),
        "extra": extra or {},
    }
    payload.update(collector_checkpoint_state(collector))
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def resolve_checkpoint_path(path: str | os.PathLike) -> Path:
    """Accepts a checkpoint file or a run directory (uses ``<dir>/checkpoints/last.pt``)."""
    p = Path(path)
    if p.is_dir():
        p = p / "checkpoints" / "last.pt"
    if not p.is_file():
        raise CheckpointError(f"resume: no checkpoint at {str(path)!r} (looked for {str(p)!r})")
    return p


def load_checkpoint(path: str | os.PathLike, *, config: dict) -> dict[str, Any]:
    """Loads with ``weights_only=True`` and refuses a checkpoint from an incompatible config.

    Raises:
        CheckpointError: unreadable file, unknown format, or structural config fields that differ
            (each listed with the checkpoint's and this run's value).
    """
    p = resolve_checkpoint_path(path)
    try:
        payload = torch.load(p, weights_only=True, map_location="cpu")
    except Exception as err:  # noqa: BLE001  (any unpickling error means "not our checkpoint")
        raise CheckpointError(f"resume: {str(p)!r} is not a readable torchrl_tg checkpoint ({err})") from err
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"resume: {str(p)!r} is not a torchrl_tg checkpoint (format {FORMAT_VERSION})")
    mine = structural_signature(config)
    theirs = payload["signature"]
    diffs = [f"{k}: checkpoint={theirs.get(k)!r}, this run={v!r}" for k, v in mine.items() if theirs.get(k) != v]
    if diffs:
        raise CheckpointError(
            f"resume: checkpoint {str(p)!r} comes from an incompatible config:\n  " + "\n  ".join(diffs)
        )
    return payload
