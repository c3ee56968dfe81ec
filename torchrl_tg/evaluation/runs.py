"""Finding trained runs (a checkpoint, a run folder, a multirun folder) and choosing their policy.

:func:`discover_runs` turns the command line's paths into run folders: a ``.pt`` file is its
run's checkpoint; a folder with ``checkpoints/``, ``summary.json`` or ``.hydra/`` is one run (a
Hydra job that crashed before its first checkpoint still counts, so it is reported, not
dropped); any other folder is searched recursively (a ``multirun/<date>/<time>`` sweep, a seed
group's ``s<seed>/`` folders: a folder with ``seed_group.json`` is never a run itself, even with the
Hydra job's ``.hydra/`` in it). :func:`load_run` loads one run's policy and identity, or raises
:class:`RunError` with a one-line reason.

Policy selection (:data:`~torchrl_tg.evaluation.conditions.SELECTIONS`):

- ``final``: ``checkpoints/last.pt``;
- a ``.pt`` path on the command line is evaluated as given (``selection`` column ``checkpoint``);
- ``cartpole_rule`` (thesis 5.2): among the checkpoints kept along training
  (``checkpoints/history/*.pt``, written with ``keep_checkpoints=true``), the first whose
  100-episode training average reaches the threshold (500 on CartPole-v1), else the one with the
  best such average. A run trained without kept checkpoints is reported, not silently evaluated
  at its final policy.

The label of a run (:func:`run_label`, the ``algorithm`` column) is the method's name (``tg_ppo``,
``ppo``, ``tg_ac``, ...; :func:`torchrl_tg.training.config.method_label`), with ``-G``/``-U``/``-KL``
appended for a baseline without an adversary trained under Gaussian/uniform/``kl_ball`` noise:
``ppo`` is vanilla PPO, ``ppo-G`` DR-G, ``ppo-U`` DR-U and ``ppo-KL`` DR over TG's KL ball (random
per-episode kernels of TG's uncertainty set, :mod:`torchrl_tg.envs.kl_ball`). Where one label covers
several experiments, the evaluation adds what tells them apart
(:func:`~torchrl_tg.evaluation.experiments.experiment_labels`).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf

from torchrl_tg import run_folder as rf
from torchrl_tg.run_folder import RunFolder
from torchrl_tg.training.checkpoint import POLICY_MODELS
from torchrl_tg.training.config import has_adversary, method_label
from torchrl_tg.training.factories import check_env_id, make_env, make_models

#: Suffix of a baseline's label per training-noise distribution (DR-G, DR-U, DR over TG's KL ball;
#: none is vanilla).
NOISE_SUFFIX = {"none": "", "gaussian": "-G", "uniform": "-U", "kl_ball": "-KL"}


class RunError(ValueError):
    """A run that cannot be evaluated (missing or corrupt checkpoint, no kept checkpoints, ...)."""


@dataclass
class LoadedRun:
    """One run's policy and the identity columns of its CSV rows.

    ``algorithm`` is :func:`run_label` until the evaluation names the run's experiment
    (:func:`~torchrl_tg.evaluation.experiments.experiment_labels`); ``models`` is ``None`` when
    loaded with ``policy=False``; ``digest`` identifies the weights (:func:`weights_digest`).
    """

    run: str
    cfg: Any
    models: Any
    algorithm: str
    env: str
    seed: int
    frames: int
    commit: str | None
    selection: str
    checkpoint: str
    checkpoint_frames: int
    digest: str

    def identity(self) -> dict[str, Any]:
        return {"run": self.run, "algorithm": self.algorithm, "env": self.env, "seed": self.seed,
                "frames": self.frames, "commit": self.commit or "", "selection": self.selection,
                "checkpoint_frames": self.checkpoint_frames}


def run_label(cfg: Any) -> str:
    """``tg_ppo``, ``ppo`` (vanilla), ``ppo-G`` (DR-G), ``ppo-U`` (DR-U) or ``ppo-KL`` (random kernels
    of TG's KL ball, ``env.noise.distribution=kl_ball``), and so on.

    ``cfg`` is a run's stored config (DictConfig or plain dict).

    Examples:
        >>> from torchrl_tg.evaluation.runs import run_label
        >>> run_label({"algo": {"name": "ppo"}, "adversary": {"name": "tg"},
        ...            "env": {"noise": {"distribution": "gaussian"}}})
        'tg_ppo'
        >>> run_label({"algo": {"name": "ppo"}, "adversary": {"name": "none"},
        ...            "env": {"noise": {"distribution": "uniform"}}})
        'ppo-U'
        >>> run_label({"algo": {"name": "ppo"}, "adversary": {"name": "none"},
        ...            "env": {"noise": {"distribution": "kl_ball"}}})
        'ppo-KL'
    """
    label = method_label(cfg)
    if not has_adversary(cfg):
        dist = cfg["env"]["noise"]["distribution"]
        if dist not in NOISE_SUFFIX:
            raise ValueError(f"env.noise.distribution: unknown distribution {dist!r}; "
                             f"expected one of {tuple(NOISE_SUFFIX)}")
        label += NOISE_SUFFIX[dist]
    return label


def weights_digest(state: Mapping[str, Any]) -> str:
    """SHA-256 of a checkpoint's policy (the :data:`~torchrl_tg.training.checkpoint.POLICY_MODELS`
    of its ``models``), names, dtypes and shapes included: equal for the same policy in any file
    (a copy, the run's policy-only checkpoint).

    Examples:
        >>> import torch
        >>> from torchrl_tg.evaluation.runs import weights_digest
        >>> a = {"actor": {"w": torch.ones(2)}, "critic": {"w": torch.zeros(1)}}
        >>> weights_digest(a) == weights_digest({"actor": {"w": torch.ones(2)}}), weights_digest(a) == weights_digest(
        ...     {"actor": {"w": torch.ones(2, dtype=torch.float64)}})
        (True, False)
    """
    h = hashlib.sha256()

    def feed(node: Any, name: str) -> None:
        if isinstance(node, Mapping):
            for k in sorted(node, key=str):
                feed(node[k], f"{name}/{k}")
        elif isinstance(node, torch.Tensor):
            t = node.detach().cpu().contiguous()
            h.update(f"{name}:{t.dtype}:{tuple(t.shape)}:".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
        else:
            h.update(f"{name}={node!r};".encode())

    feed({k: state[k] for k in POLICY_MODELS if k in state}, "")
    return h.hexdigest()


#: the config nodes that decide a run's networks (:func:`~torchrl_tg.training.factories.make_models`)
ARCHITECTURE_NODES = ("algo", "adversary", "env", "collector")
#: untouched networks per architecture, copied for each run (:func:`rebuild_models`); a few at most
_TEMPLATES: dict[str, Any] = {}
_MAX_TEMPLATES = 8


def rebuild_models(config: Mapping[str, Any], state: Mapping[str, Any], *, cfg: Any = None) -> tuple[Any, Any]:
    """``(cfg, models)`` of a checkpoint: its ``config`` (a DictConfig; ``cfg``, when given, is
    ``OmegaConf.create(config)`` made already) and the run's networks
    (:func:`~torchrl_tg.training.factories.make_models`) holding ``state`` (the payload's ``"models"``).

    The networks of one architecture (the config's :data:`ARCHITECTURE_NODES`; the seeds of a group
    share one) are built once, with a TorchRL proof env for their specs, and deep-copied for every
    further run before ``state`` is loaded: building them was a fifth of a 15-agent group
    evaluation's time (``docs/results/evaluation_speed/``).
    """
    import copy

    cfg = OmegaConf.create(config) if cfg is None else cfg
    key = json.dumps({k: config.get(k) for k in ARCHITECTURE_NODES}, sort_keys=True, default=str)
    template = _TEMPLATES.get(key)
    if template is None:
        proof = make_env(cfg.env, seed=0)
        n_envs = cfg.collector.num_envs * cfg.collector.num_workers
        template = make_models(cfg.algo, cfg.adversary, cfg.env, proof,
                               env_batch_shape=(n_envs,) if n_envs > 1 else ())
        proof.close()
        if len(_TEMPLATES) >= _MAX_TEMPLATES:
            _TEMPLATES.pop(next(iter(_TEMPLATES)))
        _TEMPLATES[key] = template
    models = copy.deepcopy(template)
    models.load_state_dict(state)
    return cfg, models


def _is_run_dir(p: Path) -> bool:
    folder = RunFolder(p)
    if folder.is_group():  # num_seeds > 1: the runs are its s<seed>/ folders (its .hydra/
        return False       # is the Hydra job's, not a run's)
    return folder.is_run()


def discover_runs(paths: list[str | Path]) -> list[Path]:
    """Run folders under ``paths`` (sorted within each path, duplicates dropped, order kept).

    Raises:
        RunError: a path that does not exist (a typo should not evaluate nothing silently).
    """
    out: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise RunError(f"{str(raw)!r}: no such file or folder")
        if p.is_file():
            found = [p]  # that checkpoint, whatever the selection
        elif _is_run_dir(p) and not (p / "multirun.yaml").is_file():
            found = [p]
        else:
            names = (rf.CHECKPOINTS_DIR, rf.SUMMARY_FILE, rf.HYDRA_DIR)
            found = sorted({q.parent
                            for pattern in (f"**/{name}" for name in names)
                            for q in p.glob(pattern)
                            if rf.HISTORY_DIR not in q.parts[len(p.parts):]})
            found = [f for f in found if _is_run_dir(f) and f != p]
        for f in found:
            if f not in out:
                out.append(f)
    return out


def repeated_paths(paths: list[str | Path]) -> list[str]:
    """One line per run that two of ``paths`` both hold (a path given twice, a folder and a run in
    it), which :func:`discover_runs` lists once."""
    seen: dict[Path, str] = {}
    lines = []
    for raw in paths:
        for run in discover_runs([raw]):
            if run in seen:
                lines.append(f"run {str(run)!r} is under two of the given paths ({seen[run]!r} and "
                             f"{str(raw)!r}): evaluated once")
            else:
                seen[run] = str(raw)
    return lines


def expected_jobs(sweep: str | Path) -> list[list[str]] | None:
    """The jobs (override lists, in job-number order) of the Hydra sweep whose ``multirun.yaml`` is
    in ``sweep``, as Hydra's basic sweeper expands them (``hydra.sweeper.params`` first, then the
    command line's overrides, the later value of a key winning); ``None`` for another sweeper or an
    unreadable file."""
    try:
        cfg = OmegaConf.load(Path(sweep) / "multirun.yaml")
        target = str(OmegaConf.select(cfg, "hydra.sweeper._target_", default="") or "")
        if not target.endswith("BasicSweeper"):
            return None
        params = OmegaConf.select(cfg, "hydra.sweeper.params", default=None)
        params = OmegaConf.to_container(params, resolve=False) if params is not None else {}
        task = OmegaConf.select(cfg, "hydra.overrides.task", default=None)
        task = list(OmegaConf.to_container(task, resolve=False)) if task is not None else []
        from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
        from hydra.core.override_parser.overrides_parser import OverridesParser

        overrides = OverridesParser.create().parse_overrides([f"{k}={v}" for k, v in params.items()] + task)
        return [list(job) for batch in BasicSweeper.split_arguments(overrides, None) for job in batch]
    except Exception:  # noqa: BLE001  (not a sweep this version can expand: no check, no false alarm)
        return None


def missing_jobs(path: str | Path) -> list[str]:
    """One line per job of the Hydra sweeps at or under ``path`` that has no job folder.

    A job that crashed still has its folder (Hydra writes ``.hydra/`` before the job runs; it is
    reported by :func:`load_run`); a job with no folder at all never started (a SLURM array task
    cancelled or still pending) and would otherwise be silently absent. Each job folder's number is
    read from its ``.hydra/hydra.yaml`` (``hydra.job.num``).
    """
    path = Path(path)
    if not path.is_dir():
        return []
    sweeps = [path] if (path / "multirun.yaml").is_file() else sorted(q.parent for q in path.glob("**/multirun.yaml"))
    lines = []
    for sweep in sweeps:
        jobs = expected_jobs(sweep)
        if jobs is None:
            continue
        found = set()
        for hydra_yaml in sweep.glob(f"**/{rf.HYDRA_DIR}/hydra.yaml"):
            try:
                num = OmegaConf.select(OmegaConf.load(hydra_yaml), "hydra.job.num", default=None)
            except Exception:  # noqa: BLE001  (an unreadable file: that folder still counts below)
                num = None
            if num is not None:
                found.add(int(num))
        values: dict[str, set[str]] = {}
        for job in jobs:
            for o in job:
                values.setdefault(o.split("=", 1)[0], set()).add(o)
        swept = {k for k, v in values.items() if len(v) > 1}  # name a job by what the sweep varies
        lines += [f"sweep {str(sweep)!r}, job {num} ({' '.join(o for o in job if o.split('=', 1)[0] in swept)}): "
                  "no job folder (never started, or lost)" for num, job in enumerate(jobs) if num not in found]
    return lines


def _read(path: Path) -> dict[str, Any]:
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:  # noqa: BLE001  (any unpickling error: not a usable checkpoint)
        raise RunError(f"{str(path)!r} is truncated or corrupt (torch.load: {type(err).__name__})") from None
    if not isinstance(payload, dict) or "models" not in payload or "config" not in payload:
        raise RunError(f"{str(path)!r} is not a torchrl_tg checkpoint (no models/config)")
    return payload


def select_checkpoint(run: Path, selection: str, threshold: float = 500.0) -> tuple[Path, dict[str, Any]]:
    """The checkpoint file that ``selection`` picks in ``run``, and its loaded payload."""
    folder = RunFolder(run)
    if selection == "final":
        path = folder.checkpoint
        if not path.is_file():
            raise RunError(f"no checkpoint (looked for {str(path)!r})")
        return path, _read(path)
    history = sorted(folder.history.glob("*.pt"))
    if not history:
        raise RunError("selection=cartpole_rule needs the checkpoints kept along training "
                       f"({str(folder.history)!r} is empty: train with keep_checkpoints=true)")
    scored = []
    for path in history:
        payload = _read(path)
        avg = (payload.get("extra") or {}).get("train_return_last100")
        scored.append((int(payload["frames"]), -float("inf") if avg is None else float(avg), path, payload))
    scored.sort(key=lambda t: t[0])
    for _frames, avg, path, payload in scored:
        if avg >= threshold:
            return path, payload
    best = max(scored, key=lambda t: (t[1], -t[0]))
    return best[2], best[3]


def prune_history(run: str | Path, threshold: float = 500.0) -> list[Path]:
    """Deletes the kept checkpoints of ``run`` that ``cartpole_rule`` can no longer select; returns them.

    The rule picks the first checkpoint whose 100-episode training average reaches ``threshold``,
    else the earliest with the best average. Whatever training adds later, its pick is then either
    today's pick or a later checkpoint, so every kept checkpoint but today's pick can go: 2 files per
    seed (this one and ``last.pt``) instead of one per ``checkpoint_interval`` (CartPole at the
    thesis's scale keeps 25 x 220 KB per seed otherwise). Prune with the threshold you will select
    with. A run with no kept checkpoints is left alone.
    """
    run = Path(run)
    history = sorted(RunFolder(run).history.glob("*.pt"))
    if not history:
        return []
    keep, _ = select_checkpoint(run, "cartpole_rule", threshold)
    gone = [p for p in history if p != keep]
    for p in gone:
        p.unlink()
    return gone


def git_commit(run: Path, payload: dict[str, Any] | None = None) -> str | None:
    """The training commit: ``summary.json``'s ``commit``, else the checkpoint's, else ``None``."""
    summary = RunFolder(run).summary
    if summary.is_file():
        try:
            commit = json.loads(summary.read_text()).get("commit")
        except ValueError:
            commit = None
        if commit:
            return str(commit)
    extra = (payload or {}).get("extra") or {}
    return extra.get("commit") or None


def load_run(run: str | Path, *, selection: str = "final", threshold: float = 500.0,
             policy: bool = True) -> LoadedRun:
    """Loads the selected policy of ``run`` (weights only) and its identity.

    ``policy=False`` reads the identity only (``models`` is ``None``; no env is built): for a run
    whose episodes are all evaluated already.

    Raises:
        RunError: missing or corrupt checkpoint, no kept checkpoints for ``cartpole_rule``, or an
            ``env.id`` that names a module to import (``"this:Foo-v0"``) or no registered env.
    """
    run = Path(run)
    if run.is_file():  # an explicit checkpoint file
        path, payload, selection = run, _read(run), "checkpoint"
        run = RunFolder.of_checkpoint(run).path
    else:
        path, payload = select_checkpoint(run, selection, threshold)
    made = OmegaConf.create(payload["config"])  # (made once, for the check and the rebuild)
    try:  # the checkpoint's env.id is what the evaluation builds: no "module:" import from it
        check_env_id(OmegaConf.select(made, "env.id"))
    except ValueError as err:
        raise RunError(f"{str(path)!r}: {err}") from None
    try:
        if policy:
            cfg, models = rebuild_models(payload["config"], payload["models"], cfg=made)
        else:
            cfg, models = made, None
    except Exception as err:  # noqa: BLE001  (a checkpoint from another version of the code)
        raise RunError(f"{str(path)!r}: cannot rebuild the policy ({type(err).__name__}: "
                       f"{(str(err).splitlines() or [''])[0][:160]})") from None
    final_frames = payload["frames"]
    summary = RunFolder(run).summary
    if selection != "final" and summary.is_file():
        try:
            final_frames = int(json.loads(summary.read_text()).get("frames", final_frames))
        except ValueError:
            pass
    return LoadedRun(
        run=str(path) if selection == "checkpoint" else str(run), cfg=cfg, models=models, algorithm=run_label(cfg), env=str(cfg.env.id),
        seed=int(cfg.seed), frames=int(final_frames), commit=git_commit(run, payload),
        selection=selection, checkpoint=str(path), checkpoint_frames=int(payload["frames"]),
        digest=weights_digest(payload["models"]),
    )
