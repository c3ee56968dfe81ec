"""Evaluate trained runs under other noise levels (the thesis's "1x" and "10x" tables).

Library use (returns data; writes files only when ``out`` is given)::

    from torchrl_tg.training.robustness import evaluate_robustness
    report = evaluate_robustness(["outputs/run_a", "outputs/run_b"], stds=[0.01, 0.1], episodes=20)
    report["rows"]     # one dict per run and std
    report["summary"]  # {env: {label: {str(std): {"mean", "sem", "seeds"}}}}

Command line (the same function, writing ``robustness.csv``, ``robustness.json`` and
``robustness.png`` into ``--out``)::

    torchrl-tg-robustness RUN_DIR [RUN_DIR ...] --std 0.01 0.1 --episodes 20 --out DIR
    python -m torchrl_tg.training.robustness RUN_DIR [RUN_DIR ...] --std 0.01 0.1 --out DIR

Each ``RUN_DIR`` is a training run's output directory (``checkpoints/last.pt`` holds the weights
and the config). The policy is rebuilt from the checkpoint's own config, loaded with
``weights_only=True``, and run deterministically for ``episodes`` episodes under Gaussian velocity
noise of each ``std``. The summary groups runs by environment and label: the mean over runs
(seeds) of each run's mean return, and the standard error across them
(:func:`torchrl_tg.stats.sample_stats`).

The label of a run (:func:`run_label`) is the method's name (``tg_ppo``, ``ppo``, ``tg_ac``, ...;
:func:`torchrl_tg.training.config.method_label`), with ``-G``/``-U`` appended for a baseline
without an adversary trained under Gaussian/uniform noise: ``ppo`` is vanilla PPO, ``ppo-G`` DR-G
and ``ppo-U`` DR-U.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf

from torchrl_tg.stats import sample_stats
from torchrl_tg.training.checkpoint import CheckpointError, resolve_checkpoint_path
from torchrl_tg.training.config import has_adversary, method_label
from torchrl_tg.training.episodes import evaluate_policy
from torchrl_tg.training.factories import make_env, make_models
from torchrl_tg.training.reports import pyplot, save_figure, write_tables

#: Suffix of a baseline's label per training-noise distribution (DR-G, DR-U; none is vanilla).
NOISE_SUFFIX = {"none": "", "gaussian": "-G", "uniform": "-U"}


def run_label(cfg: Any) -> str:
    """``tg_ppo``, ``ppo`` (vanilla), ``ppo-G`` (DR-G) or ``ppo-U`` (DR-U), and so on.

    ``cfg`` is a run's stored config (DictConfig or plain dict).

    Examples:
        >>> from torchrl_tg.training.robustness import run_label
        >>> run_label({"algo": {"name": "ppo"}, "adversary": {"name": "tg"},
        ...            "env": {"noise": {"distribution": "gaussian"}}})
        'tg_ppo'
        >>> run_label({"algo": {"name": "ppo"}, "adversary": {"name": "none"},
        ...            "env": {"noise": {"distribution": "uniform"}}})
        'ppo-U'
    """
    label = method_label(cfg)
    if not has_adversary(cfg):
        dist = cfg["env"]["noise"]["distribution"]
        if dist not in NOISE_SUFFIX:
            raise ValueError(f"env.noise.distribution: unknown distribution {dist!r}; "
                             f"expected one of {tuple(NOISE_SUFFIX)}")
        label += NOISE_SUFFIX[dist]
    return label


def load_policy(run_dir: str | Path) -> tuple[Any, Any, int]:
    """``(cfg, models, frames)`` of a finished or checkpointed run.

    Raises:
        ValueError: no readable checkpoint in ``run_dir``.
    """
    try:
        path = resolve_checkpoint_path(run_dir)
    except CheckpointError as err:
        raise ValueError(f"run {str(run_dir)!r}: no checkpoint (looked for checkpoints/last.pt)") from err
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu")
        stored = payload["config"]
    except Exception as err:  # noqa: BLE001  (any unpickling error means "not our checkpoint")
        raise ValueError(f"run {str(run_dir)!r}: {str(path)!r} is not a readable checkpoint ({err})") from err
    cfg, models = rebuild_models(stored, payload["models"])
    return cfg, models, payload["frames"]


def rebuild_models(config: Mapping[str, Any], state: Mapping[str, Any]) -> tuple[Any, Any]:
    """``(cfg, models)`` of a checkpoint: its ``config`` (a DictConfig)
    and the run's networks (:func:`~torchrl_tg.training.factories.make_models`) holding ``state``
    (the payload's ``"models"``)."""
    cfg = OmegaConf.create(config)
    proof = make_env(cfg.env, seed=0)
    n_envs = cfg.collector.num_envs * cfg.collector.num_workers
    models = make_models(cfg.algo, cfg.adversary, cfg.env, proof,
                         env_batch_shape=(n_envs,) if n_envs > 1 else ())
    proof.close()
    models.load_state_dict(state)
    return cfg, models


def evaluate_runs(run_dirs: Sequence[str | Path], stds: Sequence[float], episodes: int,
                  seed: int = 12345) -> list[dict[str, Any]]:
    """One row per run and evaluation std: the run's identity and :func:`evaluate_policy`'s stats."""
    rows = []
    for run in run_dirs:
        cfg, models, frames = load_policy(run)
        label = run_label(cfg)
        for std in stds:
            env_cfg = OmegaConf.merge(cfg.env, {"noise": {"distribution": "gaussian", "std": std}})
            env = make_env(env_cfg, seed=seed)
            stats = evaluate_policy(env, models.actor, episodes=episodes, max_steps=cfg.eval.max_steps)
            env.close()
            rows.append({"run": str(run), "label": label, "env": cfg.env.id, "seed": cfg.seed,
                         "frames": frames, "eval_std": std, **stats})
    return rows


def summarise(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Mean over seeds of each run's mean return, and the standard error across seeds.

    Returns:
        ``{env: {label: {str(eval_std): {"mean", "sem", "seeds"}}}}``; ``sem`` is ``nan`` for a
        single seed.

    Examples:
        >>> from torchrl_tg.training.robustness import summarise
        >>> rows = [{"env": "E", "label": "ppo", "eval_std": 0.1, "return_mean": r} for r in (2.0, 4.0)]
        >>> summarise(rows)
        {'E': {'ppo': {'0.1': {'mean': 3.0, 'sem': 1.0, 'seeds': 2}}}}
    """
    groups: dict[tuple, list[float]] = defaultdict(list)
    for r in rows:
        groups[(r["env"], r["label"], r["eval_std"])].append(r["return_mean"])
    out: dict[str, Any] = {}
    for (env, label, std), vals in sorted(groups.items()):
        s = sample_stats(vals)
        out.setdefault(env, {}).setdefault(label, {})[str(std)] = {"mean": s.mean, "sem": s.sem, "seeds": s.n}
    return out


def evaluate_robustness(
    run_dirs: Sequence[str | Path],
    *,
    stds: Sequence[float] = (0.01, 0.1),
    episodes: int = 20,
    seed: int = 12345,
    out: str | Path | None = None,
) -> dict[str, Any]:
    """Evaluates each run's policy under Gaussian velocity noise of each std, and groups the results.

    Args:
        run_dirs: training run directories (each with ``checkpoints/last.pt``).

    Keyword Args:
        stds: evaluation noise standard deviations (each ``>= 0``).
        episodes: deterministic episodes per run and std (``>= 1``).
        seed: the evaluation environments' seed.
        out: if given, a folder (created) that receives ``robustness.csv`` (the rows),
            ``robustness.json`` (the summary) and ``robustness.png`` (a bar chart).

    Returns:
        ``{"rows": [...], "summary": {...}}``: :func:`evaluate_runs`'s rows and :func:`summarise`'s
        summary, exactly what the files hold.

    Raises:
        ValueError: no run, a negative std, fewer than one episode, or a run without a checkpoint.
    """
    run_dirs, stds = list(run_dirs), [float(s) for s in stds]
    if not run_dirs:
        raise ValueError("run_dirs: need at least one run directory")
    if not stds or any(not s >= 0 for s in stds):
        raise ValueError(f"stds: need one or more values >= 0, got {stds}")
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes: must be an integer >= 1, got {episodes}")
    rows = evaluate_runs(run_dirs, stds, int(episodes), seed=seed)
    summary = summarise(rows)
    if out is not None:
        write_report(rows, summary, out)
    return {"rows": rows, "summary": summary}


def write_report(rows: Sequence[Mapping[str, Any]], summary: Mapping[str, Any], out: str | Path) -> None:
    """Writes ``robustness.csv``, ``robustness.json`` and ``robustness.png`` into ``out`` (created)."""
    out = write_tables(out, rows, summary, rows_name="robustness.csv", summary_name="robustness.json")
    plot(summary, out / "robustness.png")


def plot(summary: Mapping[str, Any], path: Path) -> None:
    """Bar chart of the summary: one panel per env, one bar group per evaluation std."""
    plt = pyplot()
    envs = list(summary)
    fig, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 4), squeeze=False)
    for ax, env in zip(axes[0], envs):
        labels = list(summary[env])
        stds = sorted({s for lab in labels for s in summary[env][lab]}, key=float)
        width = 0.8 / max(len(labels), 1)
        for i, lab in enumerate(labels):
            means = [summary[env][lab].get(s, {}).get("mean", float("nan")) for s in stds]
            sems = [summary[env][lab].get(s, {}).get("sem", 0.0) for s in stds]
            xs = [j + i * width for j in range(len(stds))]
            ax.bar(xs, means, width, yerr=[0 if math.isnan(e) else e for e in sems], label=lab, capsize=3)
        ax.set_xticks([j + 0.4 - width / 2 for j in range(len(stds))], [f"std {s}" for s in stds])
        ax.set_title(env)
        ax.set_ylabel("deterministic return")
        ax.legend()
    save_figure(fig, path)


def main(argv: Sequence[str] | None = None) -> int:
    """``torchrl-tg-robustness``: parses the arguments and calls :func:`evaluate_robustness`."""
    p = argparse.ArgumentParser(prog="torchrl-tg-robustness",
                                description="Evaluate training runs under other noise levels.")
    p.add_argument("runs", nargs="+", help="training run directories (with checkpoints/last.pt)")
    p.add_argument("--std", type=float, nargs="+", default=[0.01, 0.1], help="evaluation noise stds")
    p.add_argument("--episodes", type=int, default=20, help="deterministic episodes per run and std")
    p.add_argument("--seed", type=int, default=12345, help="evaluation environments' seed")
    p.add_argument("--out", required=True, help="output folder (created)")
    a = p.parse_args(argv)
    if any(s < 0 for s in a.std):
        p.error(f"--std must be >= 0, got {a.std}")
    if a.episodes < 1:
        p.error(f"--episodes must be >= 1, got {a.episodes}")
    torch.set_num_threads(1)
    try:
        report = evaluate_robustness(a.runs, stds=a.std, episodes=a.episodes, seed=a.seed, out=a.out)
    except ValueError as err:
        p.exit(2, f"{p.prog}: error: {err}\n")
    print(json.dumps(report["summary"], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
