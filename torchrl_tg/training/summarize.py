"""Collect finished ``train.py`` runs into a table and a learning-curve figure.

    python -m torchrl_tg.training.summarize RUN_DIR [RUN_DIR ...] --out DIR

Reads each run's ``summary.json`` (final deterministic evaluation) and its CSV logs
(``eval/return_mean`` over frames) and writes ``DIR/runs.csv`` (one row per run),
``DIR/summary.json`` (mean and standard error over seeds per env and label) and ``DIR/curves.png``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from collections import defaultdict
from pathlib import Path

from omegaconf import OmegaConf

from torchrl_tg.training.robustness import run_label


def _curve(run: Path) -> list[tuple[int, float]]:
    files = sorted(run.glob("logs/*/scalars/eval/return_mean.csv"))
    if not files:
        return []
    rows = [line.split(",") for line in files[0].read_text().splitlines() if line]
    return [(int(float(s)), float(v)) for s, v in rows]


def collect(run_dirs: list[str]) -> list[dict]:
    rows = []
    for r in run_dirs:
        run = Path(r)
        summary_path = run / "summary.json"
        if not summary_path.is_file():
            continue
        s = json.loads(summary_path.read_text())
        cfg = OmegaConf.create(s["config"])
        ev = s["final_eval"]
        rows.append({
            "run": str(run), "env": cfg.env.id, "label": run_label(cfg), "seed": cfg.seed,
            "frames": s["frames"], "final_return_mean": ev.get("return_mean"),
            "final_return_sem": ev.get("return_sem"), "final_episodes": ev.get("episodes"),
            "train_return_last100": s.get("train_return_last100"),
        })
    return rows


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="Summarise train.py runs.")
    p.add_argument("runs", nargs="+")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = collect(a.runs)
    if not rows:
        raise SystemExit("summarize: no finished run (summary.json) among the given directories")
    with open(out / "runs.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    groups: dict[tuple[str, str], list[float]] = defaultdict(list)
    for r in rows:
        groups[(r["env"], r["label"])].append(r["final_return_mean"])
    summary: dict = {}
    for (env, label), vals in sorted(groups.items()):
        n = len(vals)
        mean = sum(vals) / n
        sd = math.sqrt(sum((v - mean) ** 2 for v in vals) / (n - 1)) if n > 1 else float("nan")
        summary.setdefault(env, {})[label] = {"final_return_mean": mean, "sem_over_seeds": sd / math.sqrt(n),
                                              "seeds": n, "per_seed": vals}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({r["env"] for r in rows})
    fig, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 3.5), squeeze=False)
    for ax, env in zip(axes[0], envs):
        for r in rows:
            if r["env"] != env:
                continue
            pts = _curve(Path(r["run"]))
            if pts:
                ax.plot(*zip(*pts), label=f"{r['label']} s{r['seed']}", alpha=0.8)
        ax.set_title(env)
        ax.set_xlabel("frames")
        ax.set_ylabel("eval return (deterministic)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=120)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
