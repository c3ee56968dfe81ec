"""The strongest-of-attacks table on the committed Hopper agents (README.md in this folder).

    .venv/bin/python docs/results/evaluation/strongest_attack/run.py --out docs/results/evaluation/strongest_attack

Trains every attacker (agents x families x restarts) as one group, evaluates each, writes
attackers.csv / attack_episodes.csv / attackers.pt (reused by a rerun) and worst.csv / strongest.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch

from torchrl_tg.evaluation.aggregate import strongest_markdown, strongest_of, write_csv
from torchrl_tg.evaluation.attack import AttackConfig
from torchrl_tg.evaluation.runs import discover_runs, load_run
from torchrl_tg.evaluation.strongest_attack import StrongestAttackCondition, strongest_attack


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("paths", nargs="*", default=["experiments/state/evaluation/hopper"])
    p.add_argument("--out", required=True)
    p.add_argument("--radius", type=float, default=0.1)
    p.add_argument("--std", type=float, default=None)
    p.add_argument("--frames", type=int, default=20_000)
    p.add_argument("--restarts", type=int, default=2)
    p.add_argument("--families", nargs="+", default=["si", "sd"])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--agents", type=int, default=None, help="the first N runs only (a smoke run)")
    p.add_argument("--no-project", action="store_true")
    p.add_argument("--reprojections", type=int, default=0,
                   help="extra projections of a state-dependent attacker on its own states (default 0)")
    p.add_argument("--projection-batches", type=int, default=1,
                   help="batches of its own states each projection pools (default 1)")
    p.add_argument("--check-batches", type=int, default=1,
                   help="fresh batches the reached KL (kl_check) and its SE pool (default 1)")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    runs = [load_run(r) for r in discover_runs(a.paths)][: a.agents]
    cond = StrongestAttackCondition(a.radius, a.frames, a.std)
    base = AttackConfig(beta=0.05, gamma=1.0, lmbda=1.0, frames_per_batch=1_000, minibatch=100)
    t0 = time.perf_counter()
    res = strongest_attack(runs, cond, base=base, families=tuple(a.families), restarts=a.restarts,
                           episodes=a.episodes, project=not a.no_project,
                           reprojections=a.reprojections, projection_batches=a.projection_batches,
                           check_batches=a.check_batches, out=a.out)
    worst = strongest_of(res["attackers"])
    write_csv(Path(a.out) / "worst.csv", worst["agents"])
    (Path(a.out) / "strongest.md").write_text(strongest_markdown(worst))
    timing = {"train_seconds": res["train_seconds"], "eval_seconds": res["eval_seconds"],
              "total_seconds": time.perf_counter() - t0, "attackers": len(res["attackers"]),
              "argv": sys.argv[1:], "load_average": os.getloadavg()}
    (Path(a.out) / "timing.json").write_text(json.dumps(timing, indent=1) + "\n")
    print(strongest_markdown(worst))
    print(timing)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
