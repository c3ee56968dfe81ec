"""Copies the CartPole sweep's group folders into experiments/state/cartpole/, small enough for git.

Per group: ``seed_group.json`` (so run.sh skips a complete group and resumes a stopped one) and per
seed ``summary.json``, ``PREEMPTED`` if present, the logs the curves and the README's numbers read
(``train/episode_return``, ``eval/return_mean``, ``adversary/kl``), and the checkpoints:
``last.pt`` plus the kept history (run.sh prunes it to the one the CartPole rule can still pick) for
a group that is not evaluated yet or not complete; none for a group already evaluated (``--evaluated``
lists the noise folders, e.g. ``pg_std0.003 pg_std0.01``).

    python docs/results/cartpole/save_state.py [--runs runs/cartpole] [--evaluated pg_std0.003 pg_std0.01]
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

LOGS = ("train/episode_return.csv", "eval/return_mean.csv", "adversary/kl.csv")


def save(runs: Path, out: Path, evaluated: set[str]) -> None:
    for group in sorted(p for p in runs.glob("*_std*/*") if (p / "seed_group.json").exists()):
        dest = out / group.parent.name / group.name
        if dest.exists():
            shutil.rmtree(dest)
        dest.mkdir(parents=True)
        shutil.copy2(group / "seed_group.json", dest)
        keep_checkpoints = group.parent.name not in evaluated
        for seed in sorted(p for p in group.glob("s*") if p.is_dir()):
            d = dest / seed.name
            d.mkdir()
            for name in ("summary.json", "PREEMPTED"):
                if (seed / name).exists():
                    shutil.copy2(seed / name, d)
            for log_dir in seed.glob("logs/*/scalars"):
                for rel in LOGS:
                    src = log_dir / rel
                    if src.exists():
                        target = d / src.relative_to(seed)
                        target.parent.mkdir(parents=True, exist_ok=True)
                        shutil.copy2(src, target)
            if keep_checkpoints and (seed / "checkpoints").exists():
                shutil.copytree(seed / "checkpoints", d / "checkpoints")
        print(f"{dest}: {'with' if keep_checkpoints else 'without'} checkpoints")


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--runs", default="runs/cartpole")
    p.add_argument("--out", default="experiments/state/cartpole")
    p.add_argument("--evaluated", nargs="*", default=[])
    a = p.parse_args()
    save(Path(a.runs), Path(a.out), set(a.evaluated))
