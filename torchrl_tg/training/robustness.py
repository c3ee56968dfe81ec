"""Evaluate trained runs under other noise levels (the thesis's "1x" and "10x" tables).

    python -m torchrl_tg.training.robustness RUN_DIR [RUN_DIR ...] --std 0.01 0.1 \\
        --episodes 20 --out docs/results/learning_check

Each ``RUN_DIR`` is a ``train.py`` output directory (``checkpoints/last.pt`` + config). The policy
is rebuilt from the checkpoint's own config, loaded with ``weights_only=True``, and run
deterministically for ``--episodes`` episodes under Gaussian velocity noise of each ``--std``.
Writes ``robustness.csv`` (one row per run and std), ``robustness.json`` (grouped means and
standard errors per algorithm label) and ``robustness.png``.

The label of a run is ``<algo>`` with ``-G``/``-U`` appended for Gaussian/uniform training noise of
the PPO baseline (``ppo`` trained without noise is vanilla PPO, ``ppo-G`` is DR-G, ``ppo-U`` DR-U).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf

from torchrl_tg.training.checkpoint import resolve_checkpoint_path
from torchrl_tg.training.evaluation import evaluate_policy
from torchrl_tg.training.factories import make_env, make_models


def run_label(cfg: Any) -> str:
    """``tg_ppo``, ``ppo`` (vanilla), ``ppo-G`` (DR-G) or ``ppo-U`` (DR-U), etc."""
    name = cfg.algo.name
    if not name.startswith("tg_"):
        name += {"none": "", "gaussian": "-G", "uniform": "-U"}[cfg.env.noise.distribution]
    return name


def load_policy(run_dir: str | Path):
    """``(cfg, models)`` of a finished or checkpointed run."""
    payload = torch.load(resolve_checkpoint_path(run_dir), weights_only=True, map_location="cpu")
    cfg = OmegaConf.create(payload["config"])
    proof = make_env(cfg.env, seed=0)
    n_envs = cfg.collector.num_envs * cfg.collector.num_workers
    models = make_models(cfg.algo, cfg.adversary, cfg.env, proof,
                         env_batch_shape=(n_envs,) if n_envs > 1 else ())
    proof.close()
    models.load_state_dict(payload["models"])
    return cfg, models, payload["frames"]


def evaluate_runs(run_dirs: list[str], stds: list[float], episodes: int, seed: int = 12345) -> list[dict]:
    rows = []
    for run in run_dirs:
        cfg, models, frames = load_policy(run)
        for std in stds:
            env_cfg = OmegaConf.merge(cfg.env, {"noise": {"distribution": "gaussian", "std": std}})
            env = make_env(env_cfg, seed=seed)
            stats = evaluate_policy(env, models.actor, episodes=episodes, max_steps=cfg.eval.max_steps)
            env.close()
            rows.append({"run": str(run), "label": run_label(cfg), "env": cfg.env.id, "seed": cfg.seed,
                         "frames": frames, "eval_std": std, **stats})
    return rows


def summarise(rows: list[dict]) -> dict[str, Any]:
    """Mean over seeds of each run's mean return, and the standard error across seeds."""
    groups: dict[tuple, list[float]] = defaultdict(list)
    for r in rows:
        groups[(r["env"], r["label"], r["eval_std"])].append(r["return_mean"])
    out = {}
    for (env, label, std), vals in sorted(groups.items()):
        t = torch.tensor(vals, dtype=torch.float64)
        sem = float(t.std(unbiased=True)) / math.sqrt(len(vals)) if len(vals) > 1 else float("nan")
        out.setdefault(env, {}).setdefault(label, {})[str(std)] = {
            "mean": float(t.mean()), "sem": sem, "seeds": len(vals)}
    return out


def plot(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="Evaluate train.py runs under other noise levels.")
    p.add_argument("runs", nargs="+")
    p.add_argument("--std", type=float, nargs="+", default=[0.01, 0.1])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    if any(s < 0 for s in a.std):
        p.error(f"--std must be >= 0, got {a.std}")
    torch.set_num_threads(1)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = evaluate_runs(a.runs, a.std, a.episodes)
    with open(out / "robustness.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    summary = summarise(rows)
    (out / "robustness.json").write_text(json.dumps(summary, indent=2))
    plot(summary, out / "robustness.png")
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
