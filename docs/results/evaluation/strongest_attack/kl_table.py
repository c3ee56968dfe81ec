"""Each attacker's reached KL (``kl_check``, with its SE where the check pooled several batches) and
the summary of the KL check per folder (README.md, std0.1_pooled section).

    .venv/bin/python docs/results/evaluation/strongest_attack/kl_table.py std0.1 std0.1_reproject std0.1_pooled
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

from torchrl_tg.evaluation.aggregate import strongest_of

HERE = Path(__file__).parent


def rows_of(folder: str) -> list[dict]:
    return list(csv.DictReader((HERE / folder / "attackers.csv").open()))


def main(folders: list[str]) -> None:
    print("| folder | attackers | sd outside 10% of the radius | sd outside 5% | largest sd deviation "
          "| si largest deviation | sd check SE (median, max) | mean return | mean worst case |")
    print("|---|---|---|---|---|---|---|---|---|")
    for folder in folders:
        rows = rows_of(folder)
        dev = {f: [abs(float(r["kl_check"]) / float(r["kl_radius"]) - 1) for r in rows if r["family"] == f]
               for f in ("si", "sd")}
        ses = sorted(float(r["kl_check_se"]) / float(r["kl_radius"]) for r in rows
                     if r["family"] == "sd" and r.get("kl_check_se") not in (None, ""))
        se = f"{100 * ses[len(ses) // 2]:.1f}%, {100 * ses[-1]:.1f}%" if ses else "(one batch: none)"
        worst = strongest_of(rows)["agents"]
        print(f"| {folder} | {len(rows)} | {sum(d > 0.10 for d in dev['sd'])} / {len(dev['sd'])} "
              f"| {sum(d > 0.05 for d in dev['sd'])} | {100 * max(dev['sd']):.1f}% | {100 * max(dev['si']):.4f}% "
              f"| {se} | {sum(float(r['return_mean']) for r in rows) / len(rows):.1f} "
              f"| {sum(w['worst'] for w in worst) / len(worst):.1f} |")
    last = folders[-1]
    print()
    print(f"Per attacker ({last}): KL in nats per step, radius 0.1")
    print()
    print("| agent | family | restart | kl_dual | kl_trained | projections | kl_check +- SE | off the radius | return |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows_of(last):
        se = f" +- {float(r['kl_check_se']):.4f}" if r.get("kl_check_se") not in (None, "") else ""
        off = float(r["kl_check"]) / float(r["kl_radius"]) - 1
        agent = r["run"].split("hopper/")[-1]
        print(f"| {agent} | {r['family']} | {r['restart']} | {float(r['kl_dual']):.4f} | {float(r['kl_trained']):.4f} "
              f"| {r['projections']} | {float(r['kl_check']):.4f}{se} | {100 * off:+.1f}% | {float(r['return_mean']):.0f} |")


if __name__ == "__main__":
    main(sys.argv[1:] or ["std0.1", "std0.1_reproject", "std0.1_pooled"])
