"""The README's table: today's single attacker (docs/results/evaluation/hopper/episodes.csv) beside
the strongest of attacks (attackers.csv in this folder), per agent and per method.

    .venv/bin/python docs/results/evaluation/strongest_attack/table.py
"""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

from torchrl_tg.evaluation.aggregate import agent_stats, strongest_of

HERE = Path(__file__).parent
OLD = HERE.parent / "hopper" / "episodes.csv"
SINGLE, WEAK = "adversary_kl0.1_g1_l1_si", "gaussian_std0.01"
ORDER = ["ppo", "ppo-G", "ppo-U", "tg_ppo"]


def main() -> None:
    old: dict[tuple[str, str], list[float]] = defaultdict(list)
    kl: dict[str, float] = {}
    for r in csv.DictReader(OLD.open()):
        if r["condition"] in (SINGLE, WEAK):
            key = r["run"].replace("runs/hopper/", "experiments/state/evaluation/hopper/")
            old[(key, r["condition"])].append(float(r["return"]))
            if r["condition"] == SINGLE:
                kl[key] = float(r["kl_reached"])
    rows = list(csv.DictReader((HERE / "attackers.csv").open()))
    t = strongest_of(rows)
    agents = {a["run"]: a for a in t["agents"]}
    by_run: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by_run[r["run"]].append(r)
    print("| method | agent | weak noise 0.01 | single attacker (50k, KL reached) | strongest of 4 (attacker) "
          "| si r0 / si r1 / sd r0 / sd r1 (KL after projection, on a fresh batch) |")
    print("|---|---|---|---|---|---|")
    for alg in ORDER:
        for run in sorted(r for r in agents if agents[r]["algorithm"] == alg):
            a = agents[run]
            weak = old.get((run, WEAK), [])
            single = old.get((run, SINGLE), [])
            cells = " / ".join(f"{float(r['return_mean']):.0f} ({float(r['kl_check']):.3f})"
                               for r in sorted(by_run[run], key=lambda r: (r["family"] != "si", r["restart"])))
            print(f"| {alg} | s{run[-1]} | {sum(weak) / len(weak):.0f} | {sum(single) / len(single):.0f} "
                  f"({kl.get(run, float('nan')):.3f}) | {a['worst']:.0f} ({a['worst_attacker']}) | {cells} |")
    print()
    print("| method | weak noise, mean +- SE | single attacker, mean +- SE (median agent) | strongest of 4, mean +- SE "
          "(median agent) | si only | sd only | strongest: si / sd |")
    print("|---|---|---|---|---|---|---|")
    for m in sorted(t["methods"], key=lambda m: ORDER.index(m["algorithm"])):
        runs = [r for r in agents if agents[r]["algorithm"] == m["algorithm"]]
        weak = agent_stats({r: old[(r, WEAK)] for r in runs if old.get((r, WEAK))})
        single = agent_stats({r: old[(r, SINGLE)] for r in runs if old.get((r, SINGLE))})
        print(f"| {m['algorithm']} | {weak['mean']:.0f} +- {weak['se_agents']:.0f} | {single['mean']:.0f} +- "
              f"{single['se_agents']:.0f} ({single['median_agent']:.0f}) | {m['mean']:.0f} +- {m['se_agents']:.0f} "
              f"({m['median_agent']:.0f}) | {m['mean_si']:.0f} | {m['mean_sd']:.0f} | {m['strongest_si']} / "
              f"{m['strongest_sd']} |")


if __name__ == "__main__":
    main()
