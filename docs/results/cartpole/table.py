"""The CartPole sweep's two tables, from what run.sh wrote.

1. Training: each group's final 100-episode training average (``summary.json``'s
   ``train_return_last100``), mean +- SE across its seeds; how many seeds "solved" it (the
   thesis's rule: a 100-episode average of 500 at some checkpoint); the early-training return
   (each seed's mean logged ``train/episode_return`` over frames 20k-60k, then mean +- SE across
   seeds); and for TG groups the adversary's KL to the nominal kernel per step (each seed's mean
   logged ``adversary/kl`` over the second half of training, then the median and range across
   seeds), from the group folders (or ``experiments/state/cartpole``, which keeps those logs).
2. Test: each noise level's evaluation (``<family>_std<s>/summary.csv``), mean +- SE across agents
   per test std, the algorithms side by side.

    python docs/results/cartpole/table.py [RUNS_ROOT]     # default runs/cartpole
"""

from __future__ import annotations

import csv
import json
import statistics
import sys
from pathlib import Path

import numpy as np

from torchrl_tg.evaluation.runs import RunError, select_checkpoint
from torchrl_tg.stats import sample_stats

HERE = Path(__file__).resolve().parent


def training_table(root: Path) -> str:
    lines = ["| training std | algorithm | seeds | frames per seed | last-100 training average, mean +- SE | "
             "seeds that solved (100-episode average 500) | training return over frames 20k-60k, mean +- SE | "
             "adversary KL per step, second half, median [range] |", "|---|---|---|---|---|---|---|---|"]
    for group in sorted(p for p in root.glob("*_std*/*") if p.is_dir()):
        summaries = [json.loads(s.read_text()) for s in sorted(group.glob("s*/summary.json"))]
        if not summaries:
            continue
        last = [s["train_return_last100"] for s in summaries if s.get("train_return_last100") is not None]
        solved, known = 0, 0
        for seed_dir in sorted(p for p in group.glob("s*") if p.is_dir()):
            try:
                _, payload = select_checkpoint(seed_dir, "cartpole_rule")
            except RunError:  # kept without checkpoints
                continue
            known += 1
            solved += float((payload.get("extra") or {}).get("train_return_last100") or 0) >= 500
        stats = sample_stats(last)
        m, se = stats.mean, stats.sem
        frames = sorted({s.get("frames") for s in summaries})
        std = group.parent.name.split("_std")[1]
        early = [v[(f >= 20_000) & (f <= 60_000)].mean() for f, v in _logs(group, "train/episode_return")]
        early_stats = sample_stats(early)
        kl = sorted(v[f >= f.max() / 2].mean() for f, v in _logs(group, "adversary/kl"))
        kl_text = (f"{statistics.median(kl):.2g} [{kl[0]:.2g}, {kl[-1]:.2g}]" if kl
                   else "not kept" if group.name.startswith("tg_") else "-")
        lines.append(f"| {std} | {group.name} | {len(summaries)} | {', '.join(map(str, frames))} | "
                     f"{m:.0f} +- {se:.0f} | {f'{solved} of {known}' if known else 'n/a (no checkpoints kept)'} | "
                     f"{early_stats.mean:.0f} +- {early_stats.sem:.0f} | {kl_text} |")
    return "\n".join(lines)


def _logs(group: Path, name: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each seed's logged scalar ``name`` (CSV logger: ``frame,value`` rows) as (frames, values)."""
    out = []
    for f in sorted(group.glob(f"s*/logs/*/scalars/{name}.csv")):
        a = np.loadtxt(f, delimiter=",", ndmin=2)
        out.append((a[:, 0], a[:, 1]))
    return out


def test_table() -> str:
    out = []
    for folder in sorted(p for p in HERE.glob("*_std*") if (p / "summary.csv").exists()):
        rows = list(csv.DictReader(open(folder / "summary.csv")))
        algs = list(dict.fromkeys(r["algorithm"] for r in rows))
        stds = list(dict.fromkeys(r["std"] for r in rows))
        cell = {(r["algorithm"], r["std"]): r for r in rows}
        out.append(f"**{folder.name}** (15 agents x 50 episodes, mean +- SE across agents)\n")
        out.append("| test std | " + " | ".join(algs) + " |")
        out.append("|---|" + "---|" * len(algs))
        for s in stds:
            vals = [f"{float(cell[a, s]['mean']):.1f} +- {float(cell[a, s]['se_agents']):.1f}"
                    if (a, s) in cell else "n/a" for a in algs]
            out.append(f"| {float(s):g} | " + " | ".join(vals) + " |")
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/cartpole")
    print(training_table(root))
    print()
    print(test_table())
