"""The KL check's own spread: each saved attacker collects B fresh batches of its own states (one
group, as train_attackers collects), and its mean per-step KL is computed per batch.

    OMP_NUM_THREADS=1 .venv/bin/python docs/results/evaluation/strongest_attack/kl_se/measure.py \
        docs/results/evaluation/strongest_attack/std0.1_reproject/attackers.pt --batches 10 \
        --out docs/results/evaluation/strongest_attack/kl_se/std0.1_reproject.csv
"""

from __future__ import annotations

import argparse
import csv
import math
import statistics
import sys
import time
from dataclasses import replace

import torch
from omegaconf import OmegaConf

from torchrl_tg.collectors.seeds import SeedGroupCollector, SeedRNG
from torchrl_tg.evaluation.attack import (
    AttackConfig,
    _live_inputs,
    _mean_kl_at_scales,
    _vector_collector,
)
from torchrl_tg.evaluation.runs import load_run


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("attackers")
    p.add_argument("--batches", type=int, default=10)
    p.add_argument("--families", nargs="+", default=["sd"])
    p.add_argument("--seed-offset", type=int, default=555, help="collection seeds: attacker seed + this")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    stored = torch.load(a.attackers, weights_only=False)
    settings, attackers = stored["settings"], stored["attackers"]
    runs = [load_run(r) for r in settings["runs"]]
    base = AttackConfig(**settings["base"])
    chosen = [t for t in attackers if t.family in a.families]
    members, states, cfgs = [], [], []
    for t in chosen:
        run = runs[t.agent]
        env_cfg = OmegaConf.merge(run.cfg.env, {"noise": {"distribution": "gaussian", "std": t.std}})
        cfg = replace(base, std=t.std, seed=t.seed + a.seed_offset, kl_target=t.radius)
        torch.manual_seed(cfg.seed)
        members.append(_vector_collector(run.models.actor, t.adversary, cfg, env_cfg))
        states.append(torch.get_rng_state())
        cfgs.append(cfg)
    group = SeedGroupCollector(members, SeedRNG(states), batch_policy=True)
    kls = [[] for _ in chosen]
    lengths = [[] for _ in chosen]
    t0 = time.perf_counter()
    for b in range(a.batches):
        for g, part in enumerate(group.split(group.rollout())):
            kls[g].append(_mean_kl_at_scales(chosen[g].adversary, _live_inputs(part))(1.0))
            done = part["next", "done"].reshape(-1)
            lengths[g].append(int(done.sum()))
        print(f"batch {b}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    group.shutdown()
    rows = []
    for t, k, n in zip(chosen, kls, lengths):
        sd = statistics.stdev(k)
        mean = statistics.fmean(k)
        rows.append({"run": runs[t.agent].run, "family": t.family, "restart": t.restart, "radius": t.radius,
                     "kl_check_saved": t.kl_check, "batches": len(k), "kl_mean": mean,
                     "kl_sd_one_batch": sd, "kl_se_mean": sd / math.sqrt(len(k)),
                     "rel_sd_one_batch": sd / t.radius, "rel_dev_mean": mean / t.radius - 1,
                     "episodes_per_batch": statistics.fmean(n),
                     "kl_per_batch": " ".join(f"{x:.5f}" for x in k)})
    with open(a.out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    for r in rows:
        print(f"{r['run'].split('hopper/')[-1]} {r['family']} r{r['restart']}: saved check {r['kl_check_saved']:.4f}, "
              f"mean of {r['batches']} {r['kl_mean']:.4f}, one-batch sd {r['kl_sd_one_batch']:.4f} "
              f"({100 * r['rel_sd_one_batch']:.1f}%), episodes/batch {r['episodes_per_batch']:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
