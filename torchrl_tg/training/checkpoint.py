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
                      "keep_checkpoints", "extend_budget")

#: Options of one invocation, never restored from a stored config: ``resume=<dir>`` takes them from
#: this command (its defaults unless overridden), so a run stopped with ``stop_after_frames`` and
#: resumed with ``resume=<dir>`` alone runs on to its budget. The logger's backend, project and
#: group stay the run's (its curve stays in one place).
PER_INVOCATION_FIELDS = ("resume", "stop_after_frames", "checkpoint_interval", "keep_checkpoints",
                         "extend_budget", "logger.progress_bar", "logger.log_interval")

#: The one maths field ``extend_budget=true`` lets grow: the run's frame budget.
BUDGET_FIELD = "collector.total_frames"

FORMAT_VERSION = 1


def config_leaves(node: Any, prefix: str = "") -> dict[str, Any]:
    """The leaves of a plain-dict config by dotted name.

    Examples:
        >>> config_leaves({"seed": 0, "env": {"id": "Hopper-v5", "noise": {"std": 0.01}}})
        {'seed': 0, 'env.id': 'Hopper-v5', 'env.noise.std': 0.01}
    """
    if isinstance(node, dict):
        out: dict[str, Any] = {}
        for k, v in node.items():
            out.update(config_leaves(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: node}


def config_differences(stored: dict, config: dict) -> list[str]:
    """``"field: checkpoint=..., this run=..."`` for every field outside :data:`RESUME_FREE_FIELDS`
    whose value differs between two plain-dict configs.

    Examples:
        >>> config_differences({"seed": 0, "logger": {"backend": "csv"}}, {"seed": 1, "logger": {}})
        ['seed: checkpoint=0, this run=1']
    """
    a, b = config_leaves(stored), config_leaves(config)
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
    return save_atomic(payload, path)


def _write_failure(err: BaseException, folder: Path) -> str | None:
    """One line for a failed write (an ``OSError``, or the error torch's C++ zip writer raises as a
    ``RuntimeError`` with its traceback), with the free space left; ``None`` for any other error."""
    if isinstance(err, OSError):
        reason = err.strerror or str(err) or type(err).__name__
    elif isinstance(err, RuntimeError) and ("inline_container" in str(err) or "PytorchStreamWriter" in str(err)):
        # "[enforce fail at inline_container.cc:672] . PytorchStreamWriter failed writing file data/0: file write failed"
        reason = "write failed: " + str(err).split("] . ", 1)[-1].splitlines()[0].strip()
    else:
        return None
    try:
        import shutil

        reason += f"; {shutil.disk_usage(folder).free / 2**20:.0f} MiB free there"
    except OSError:
        pass
    return reason


def save_atomic(payload: Any, path: str | os.PathLike) -> Path:
    """``torch.save`` to a temporary file renamed over ``path``: a crash or a full disk leaves the
    file that was there before intact.

    Raises:
        CheckpointError: the write failed (disk full, permissions, ...), in one line; the
            temporary file is removed and ``path`` keeps its previous content.
    """
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(payload, tmp)
        os.replace(tmp, path)
    except (OSError, RuntimeError) as err:
        reason = _write_failure(err, path.parent)
        if reason is None:
            raise
        tmp.unlink(missing_ok=True)
        kept = f"the previous {path.name} is kept" if path.is_file() else f"no {path.name} was written"
        raise CheckpointError(
            f"cannot write {str(path)!r} ({reason}); {kept}. Free disk space (or fix the cause) and "
            "run the same command again to continue from it."
        ) from None
    return path


#: What a policy-only checkpoint keeps of ``models``: what evaluation rebuilds the policy from (the
#: actor holds its observation normaliser's statistics; ``normalizer`` is the shared module's).
POLICY_MODELS = ("actor", "normalizer")
#: What it keeps of ``extra``: what evaluation reads (the training commit, the CartPole rule's score).
POLICY_EXTRA = ("commit", "train_return_last100", "budget_extensions")


def policy_checkpoint(payload: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint cut to the policy: ``format_version``, ``config``, ``frames``, the
    :data:`POLICY_MODELS` and ``extra`` marked ``policy_only``.

    For a finished run that is kept only to be evaluated (a campaign's committed state): about a
    third of a full checkpoint (no critic, adversary, optimisers, RNG or env snapshot). Evaluation
    loads it as it loads a full one (:func:`~torchrl_tg.evaluation.runs.load_run`);
    :func:`load_checkpoint` refuses to resume from it.

    Raises:
        CheckpointError: ``payload`` is not a torchrl_tg checkpoint holding a policy.

    Examples:
        >>> full = {"format_version": FORMAT_VERSION, "config": {}, "frames": 8, "iteration": 1,
        ...         "models": {"actor": {}, "normalizer": {}, "critic": {}}, "optimizers": {},
        ...         "extra": {"commit": "abc", "evaluation": {}}}
        >>> cut = policy_checkpoint(full)
        >>> sorted(cut["models"]), cut["extra"]
        (['actor', 'normalizer'], {'commit': 'abc', 'policy_only': True})
    """
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"policy_checkpoint: not a torchrl_tg checkpoint (format {FORMAT_VERSION})")
    missing = [k for k in POLICY_MODELS if k not in payload.get("models", {})]
    if missing:
        raise CheckpointError(f"policy_checkpoint: the checkpoint's models lack {missing}")
    extra = payload.get("extra") or {}
    return {
        "format_version": payload["format_version"],
        "config": payload["config"],
        "frames": int(payload["frames"]),
        "models": {k: payload["models"][k] for k in POLICY_MODELS},
        "extra": {**{k: extra[k] for k in POLICY_EXTRA if k in extra}, "policy_only": True},
    }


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


def _budget(cfg: dict) -> int | None:
    value = config_leaves(cfg).get(BUDGET_FIELD)
    return None if value is None else int(value)


def check_same_run(stored: dict, config: dict, *, frames: int, where: str,
                   extensions: list | tuple = ()) -> list[dict]:
    """Refuses (one line) a ``config`` that is not the run ``stored`` describes; returns the run's
    budget extensions, with this one appended when ``config`` extends the budget
    (``extend_budget=true`` and a larger ``collector.total_frames``).

    Raises:
        CheckpointError: fields outside :data:`RESUME_FREE_FIELDS` differ (each named with both
            values), or an extension would shrink the budget.

    Examples:
        >>> check_same_run({"collector": {"total_frames": 256}}, {"collector": {"total_frames": 512},
        ...                "extend_budget": True}, frames=256, where="r")
        [{'at_frames': 256, 'from': 256, 'to': 512}]
    """
    diffs = config_differences(stored, config)
    old, new = _budget(stored), _budget(config)
    extensions = list(extensions)
    budget_diff = [d for d in diffs if d.startswith(BUDGET_FIELD + ":")]
    if budget_diff and config.get("extend_budget") and old is not None and new is not None:
        if new < max(old, frames):
            raise CheckpointError(
                f"resume: extend_budget: {BUDGET_FIELD}={new} is below the budget of {where} ({old}, "
                f"{frames} frames done); a budget can only grow")
        diffs = [d for d in diffs if d not in budget_diff]
        extensions.append({"at_frames": int(frames), "from": old, "to": new})
    if diffs:
        hint = " (to train a run past its budget, add extend_budget=true)" if diffs == budget_diff else ""
        raise CheckpointError(
            f"resume: {where} comes from a different config; only " + ", ".join(RESUME_FREE_FIELDS)
            + " may change: " + "; ".join(diffs) + hint
        )
    return extensions


def load_checkpoint(path: str | os.PathLike, *, config: dict) -> dict[str, Any]:
    """Loads with ``weights_only=True`` and refuses a checkpoint from a different config.

    ``config["extend_budget"]`` true lets ``collector.total_frames`` grow past the checkpoint's (a
    finished run trained on); the extension is appended to ``payload["extra"]["budget_extensions"]``
    (``{"at_frames", "from", "to"}``), which the next checkpoint and ``summary.json`` keep.

    Raises:
        CheckpointError: missing, truncated or unreadable file (one line naming it), unknown
            format, a policy-only checkpoint (:func:`policy_checkpoint`), or config fields outside :data:`RESUME_FREE_FIELDS` that differ (one line, each
            field with the checkpoint's and this run's value).
    """
    p = resolve_checkpoint_path(path)
    payload = _read_checkpoint(p)
    if (payload.get("extra") or {}).get("policy_only"):
        raise CheckpointError(
            f"resume: {str(p)!r} holds only the policy (a policy_checkpoint, kept to be evaluated): "
            "it has no critic, optimiser or RNG state to continue training from")
    extensions = check_same_run(payload["config"], config, frames=int(payload["frames"]),
                                where=f"checkpoint {str(p)!r}",
                                extensions=payload.get("extra", {}).get("budget_extensions", []))
    payload.setdefault("extra", {})["budget_extensions"] = extensions
    return payload


def checkpoint_frames(path: str | os.PathLike) -> int:
    """The frame count of the checkpoint at ``path`` (a file or a run folder)."""
    return int(_read_checkpoint(resolve_checkpoint_path(path))["frames"])


def commit_history(path: Path, previous: Path) -> None:
    """Keeps the checkpoint at ``path`` as ``previous`` (a hard link, else a copy), atomically, so that
    a seed group whose members were checkpointed one after the other can be put back to one frame
    count (:func:`~torchrl_tg.training.build.build_group`)."""
    if not path.is_file():
        return
    tmp = previous.with_suffix(previous.suffix + ".tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(path, tmp)
    except OSError:
        import shutil

        shutil.copyfile(path, tmp)
    os.replace(tmp, previous)


def truncate_logs(logs: str | os.PathLike, frames: int) -> int:
    r"""Drops every CSV log row logged after ``frames`` (``step > frames``); returns how many.

    TorchRL's ``CSVLogger`` writes ``<logs>/<exp>/scalars/<metric>.csv`` rows ``step,value`` and
    appends to them, so a run continued from its checkpoint at ``frames`` would otherwise log the
    frames between that checkpoint and the stop (a kill) a second time. A wandb run cannot be
    edited this way (see :func:`~torchrl_tg.training.job.run`).

    Examples:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> f = d / "r" / "scalars" / "train" / "lr.csv"
        >>> f.parent.mkdir(parents=True)
        >>> _ = f.write_text("64,0.1\n128,0.2\n192,0.3\n")
        >>> truncate_logs(d, 128), f.read_text()
        (1, '64,0.1\n128,0.2\n')
    """
    dropped = 0
    for f in sorted(Path(logs).glob("*/scalars/**/*.csv")):
        lines = f.read_text().splitlines(keepends=True)
        kept = []
        for line in lines:
            head = line.split(",", 1)[0]
            try:
                step = float(head)
            except ValueError:
                kept.append(line)  # not a data row (a header): keep
                continue
            if step <= frames and line.endswith("\n"):  # a row cut by the kill is dropped too
                kept.append(line)
        if len(kept) != len(lines):
            dropped += len(lines) - len(kept)
            tmp = f.with_suffix(".csv.tmp")
            tmp.write_text("".join(kept))
            os.replace(tmp, f)
    return dropped


def config_for_resume(cfg: Any, overrides: list[str]) -> Any:
    """The config a ``train.py resume=<run> [overrides]`` command runs: the checkpoint's stored
    config with the fields this command line names, and the per-invocation options
    (:data:`PER_INVOCATION_FIELDS`: ``stop_after_frames``, the checkpoint interval, the progress
    bar, ...), taken from ``cfg``.

    So ``resume=<run dir>`` alone continues the run as it was configured, to its budget (an old
    ``stop_after_frames`` is not restored); an override that changes the maths is then refused by
    :func:`load_checkpoint`, with the differing fields listed.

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
    for key in PER_INVOCATION_FIELDS:
        OmegaConf.update(stored, key, OmegaConf.select(cfg, key), merge=False, force_add=True)
    for item in overrides:
        key = item.lstrip("+~").split("=", 1)[0].split("@", 1)[0].replace("/", ".")
        if key.startswith("hydra"):
            continue
        OmegaConf.update(stored, key, OmegaConf.select(cfg, key), merge=False, force_add=True)
    return stored
