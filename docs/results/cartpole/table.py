"""The CartPole sweep's two tables, from what run.sh wrote.

1. Training: each group's final 100-episode training average (``summary.json``'s
   ``train_return_last100``), mean +- SE across its seeds; how many seeds "solved" it (the
   thesis's rule: a 100-episode average of 500 at some checkpoint); the early-training return
   (each seed's mean logged ``train/episode_return`` over frames 20k-60k, then mean +- SE across
   seeds); and for TG groups the adversary's KL to the nominal kernel per step (each seed's mean
   logged ``adversary/kl`` over the second half of training, then the median and range across
   seeds). Read from the group folders (``RUNS_ROOT``), or from ``training.csv`` beside this file:
   those per-seed numbers, saved from the group folders with ``--save`` (the folders themselves are
   not kept, ``experiments/state/README.md``).
2. Test: each noise level's evaluation (``<family>_std<s>/summary.csv``), mean +- SE across agents
   per test std, the algorithms side by side.

    python docs/results/cartpole/table.py                     # from training.csv
    python docs/results/cartpole/table.py RUNS_ROOT [--save]  # from runs/cartpole (--save: training.csv)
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
TRAINING_CSV = HERE / "training.csv"
FIELDS = ["group", "algorithm", "seed", "frames", "train_return_last100", "early_return", "adversary_kl", "solved"]


def seed_rows(root: Path) -> list[dict]:
    """One row per seed of every group folder ``root/<family>_std<s>/<algorithm>/s<seed>/``;
    ``None`` where a seed lacks the log or the checkpoints (``solved``)."""
    rows = []
    for group in sorted(p for p in root.glob("*_std*/*") if p.is_dir()):
        for seed_dir in sorted(p for p in group.glob("s*") if (p / "summary.json").is_file()):
            summary = json.loads((seed_dir / "summary.json").read_text())
            try:
                _, payload = select_checkpoint(seed_dir, "cartpole_rule")
                solved = int(float((payload.get("extra") or {}).get("train_return_last100") or 0) >= 500)
            except RunError:  # kept without checkpoints
                solved = None
            early = _log_mean(seed_dir, "train/episode_return", lambda f: (f >= 20_000) & (f <= 60_000))
            kl = _log_mean(seed_dir, "adversary/kl", lambda f: f >= f.max() / 2)
            rows.append({"group": group.parent.name, "algorithm": group.name, "seed": int(seed_dir.name[1:]),
                         "frames": summary.get("frames"), "train_return_last100": summary.get("train_return_last100"),
                         "early_return": early, "adversary_kl": kl, "solved": solved})
    return rows


def _log_mean(seed_dir: Path, name: str, where) -> float | None:
    """Mean of a seed's logged scalar ``name`` (CSV logger: ``frame,value`` rows) over ``where(frames)``."""
    files = sorted(seed_dir.glob(f"logs/*/scalars/{name}.csv"))
    if not files:
        return None
    a = np.loadtxt(files[0], delimiter=",", ndmin=2)
    return float(a[:, 1][where(a[:, 0])].mean())


def write_rows(rows: list[dict], path: Path) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, FIELDS)
        w.writeheader()
        w.writerows({k: ("" if r[k] is None else repr(r[k]) if isinstance(r[k], float) else r[k]) for k in FIELDS}
                    for r in rows)


def read_rows(path: Path) -> list[dict]:
    def num(v: str, kind=float):
        return None if v == "" else kind(v)

    return [{"group": r["group"], "algorithm": r["algorithm"], "seed": int(r["seed"]), "frames": num(r["frames"], int),
             "train_return_last100": num(r["train_return_last100"]), "early_return": num(r["early_return"]),
             "adversary_kl": num(r["adversary_kl"]), "solved": num(r["solved"], int)}
            for r in csv.DictReader(path.open())]


def training_table(rows: list[dict]) -> str:
    lines = ["| training std | algorithm | seeds | frames per seed | last-100 training average, mean +- SE | "
             "seeds that solved (100-episode average 500) | training return over frames 20k-60k, mean +- SE | "
             "adversary KL per step, second half, median [range] |", "|---|---|---|---|---|---|---|---|"]
    groups = sorted({(r["group"], r["algorithm"]) for r in rows})
    for family_std, algorithm in groups:
        seeds = [r for r in rows if (r["group"], r["algorithm"]) == (family_std, algorithm)]
        last = [r["train_return_last100"] for r in seeds if r["train_return_last100"] is not None]
        known = [r["solved"] for r in seeds if r["solved"] is not None]
        stats = sample_stats(last)
        frames = sorted({r["frames"] for r in seeds})
        std = family_std.split("_std")[1]
        early_stats = sample_stats([r["early_return"] for r in seeds if r["early_return"] is not None])
        kl = sorted(r["adversary_kl"] for r in seeds if r["adversary_kl"] is not None)
        kl_text = (f"{statistics.median(kl):.2g} [{kl[0]:.2g}, {kl[-1]:.2g}]" if kl
                   else "not kept" if algorithm.startswith("tg_") else "-")
        lines.append(f"| {std} | {algorithm} | {len(seeds)} | {', '.join(map(str, frames))} | "
                     f"{stats.mean:.0f} +- {stats.sem:.0f} | "
                     f"{f'{sum(known)} of {len(known)}' if known else 'n/a (no checkpoints kept)'} | "
                     f"{early_stats.mean:.0f} +- {early_stats.sem:.0f} | {kl_text} |")
    return "\n".join(lines)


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
    args = [a for a in sys.argv[1:] if a != "--save"]
    rows = seed_rows(Path(args[0])) if args else read_rows(TRAINING_CSV)
    if "--save" in sys.argv[1:]:
        write_rows(rows, TRAINING_CSV)
    print(training_table(rows))
    print()
    print(test_table())
