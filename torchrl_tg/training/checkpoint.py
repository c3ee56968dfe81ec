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

#: Config fields (or whole nodes) a resumed run may set differently from the checkpoint's: they do
#: not touch the maths of training. Every other field must be equal.
RESUME_FREE_FIELDS = ("resume", "stop_after_frames", "run_name", "checkpoint_interval", "logger",
                      "keep_checkpoints")

FORMAT_VERSION = 1


def _leaves(node: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(node, dict):
        out: dict[str, Any] = {}
        for k, v in node.items():
            out.update(_leaves(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: node}


def config_differences(stored: dict, config: dict) -> list[str]:
    """``"field: checkpoint=..., this run=..."`` for every field outside :data:`RESUME_FREE_FIELDS`
    whose value differs between two plain-dict configs.

    Examples:
        >>> config_differences({"seed": 0, "logger": {"backend": "csv"}}, {"seed": 1, "logger": {}})
        ['seed: checkpoint=0, this run=1']
    """
    a, b = _leaves(stored), _leaves(config)
    free = tuple(RESUME_FREE_FIELDS)
    return [
        f"{k}: checkpoint={a.get(k)!r}, this run={b.get(k)!r}"
        for k in sorted(set(a) | set(b))
        if not (k in free or k.startswith(tuple(f + "." for f in free))) and a.get(k) != b.get(k)
    ]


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


def _read_checkpoint(p: Path) -> dict[str, Any]:
    try:
        payload = torch.load(p, weights_only=True, map_location="cpu")
    except Exception as err:  # noqa: BLE001  (any unpickling error means "not a usable checkpoint")
        what = (str(err).strip().splitlines() or [""])[0]
        raise CheckpointError(
            f"resume: {str(p)!r} is truncated or corrupt ({type(err).__name__}: {what})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"resume: {str(p)!r} is not a torchrl_tg checkpoint (format {FORMAT_VERSION})")
    return payload


def load_checkpoint(path: str | os.PathLike, *, config: dict) -> dict[str, Any]:
    """Loads with ``weights_only=True`` and refuses a checkpoint from a different config.

    Raises:
        CheckpointError: missing, truncated or unreadable file (one line naming it), unknown
            format, or config fields outside :data:`RESUME_FREE_FIELDS` that differ (each listed with
            the checkpoint's and this run's value).
    """
    p = resolve_checkpoint_path(path)
    payload = _read_checkpoint(p)
    diffs = config_differences(payload["config"], config)
    if diffs:
        raise CheckpointError(
            f"resume: checkpoint {str(p)!r} comes from a different config (these fields change the "
            "maths of the run; only " + ", ".join(RESUME_FREE_FIELDS) + " may change):\n  " + "\n  ".join(diffs)
        )
    return payload


def config_for_resume(cfg: Any, overrides: list[str]) -> Any:
    """The config a ``train.py resume=<run> [overrides]`` command runs: the checkpoint's stored
    config with only the fields this command line names taken from ``cfg``.

    So ``resume=<run dir>`` alone continues the run as it was configured; an override that changes
    the maths is then refused by :func:`load_checkpoint`, with the differing fields listed.

    Args:
        cfg: the composed config of this command (its ``resume`` field names the checkpoint).
        overrides: this command line's overrides (Hydra's ``overrides.task``).
    """
    from omegaconf import OmegaConf

    group_index = Path(cfg.resume) / "seed_group.json"  # a num_seeds > 1 group (training/seeds.py)
    if group_index.is_file():
        import json

        stored = OmegaConf.create(json.loads(group_index.read_text())["config"])
    else:
        stored = OmegaConf.create(_read_checkpoint(resolve_checkpoint_path(cfg.resume))["config"])
    for item in overrides:
        key = item.lstrip("+~").split("=", 1)[0].split("@", 1)[0].replace("/", ".")
        if key.startswith("hydra"):
            continue
        OmegaConf.update(stored, key, OmegaConf.select(cfg, key), merge=False, force_add=True)
    return stored
