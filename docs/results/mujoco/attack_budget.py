"""The worst case without the attackers that overshot their KL budget (a sensitivity check of C4).

    python docs/results/mujoco/attack_budget.py docs/results/mujoco/attackers.csv --out docs/results/mujoco

Each agent's reported worst case (PLAN.md, "Evaluation"; ``worst = 1`` in ``attackers.csv``) is the
minimum of its attackers' mean returns. A state-dependent attacker's KL is fitted to the radius on
some batches and checked on fresh ones (``kl_check``); where the check lies above ``1 + tol`` times
the radius, that attacker may have spent more than the budget, and the worst case it sets may be
lower than the budget allows. (An attacker below the radius spent less: the minimum stays an upper
bound of the budget's worst case, so those are kept.) This recomputes every agent's worst case over
the attackers whose ``kl_check <= (1 + tol) * kl_radius`` (tolerance 0.1: issue 25's 10%) and
repeats the attack comparisons of C4 (``tg_default`` vs ``kl_ball``) and of TG vs each baseline on
both definitions: one-sided Mann-Whitney U on the agents' worst cases, raw p (exploratory: the
pre-registered C4 test stays the one in ``tests.csv``).

Writes ``attack_budget.csv`` (per attack std, env, method: agents, attackers dropped, mean worst
case on both definitions) and ``attack_budget_tests.csv``.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from analyze import one_sided_mwu  # noqa: E402

PAIRS = (("tg_default", "kl_ball"), ("tg_default", "ppo"), ("tg_default", "ppo-G"), ("tg_default", "ppo-U"),
         ("tg_thesis", "ppo"), ("tg_thesis", "ppo-G"), ("tg_thesis", "ppo-U"))


def worst_cases(rows: list[dict], tol: float) -> dict[tuple[str, float, str], dict[int, tuple[float, float, int]]]:
    """``(env, std, method) -> {seed: (worst over all attackers, worst within budget, attackers dropped)}``.

    Examples:
        >>> rows = [dict(env="E", std="0.01", method="m", seed="0", kl_radius="0.1", kl_check=k,
        ...              return_mean=r) for k, r in (("0.12", "5"), ("0.1", "7"), ("0.09", "8"))]
        >>> worst_cases(rows, 0.1)[("E", 0.01, "m")][0]
        (5.0, 7.0, 1)
    """
    per: dict[tuple, dict[int, list[tuple[float, bool]]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        if str(r.get("diverged") or 0) != "0":  # no attacker (its training diverged), no return
            continue
        within = float(r["kl_check"]) <= (1 + tol) * float(r["kl_radius"])
        per[(r["env"], float(r["std"]), r["method"])][int(r["seed"])].append((float(r["return_mean"]), within))
    out = {}
    for key, agents in per.items():
        out[key] = {}
        for seed, attackers in agents.items():
            kept = [v for v, ok in attackers if ok]
            if not kept:
                raise ValueError(f"attack_budget: every attacker of {key} seed {seed} overshot its budget")
            out[key][seed] = (min(v for v, _ in attackers), min(kept), len(attackers) - len(kept))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("attackers", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--tol", type=float, default=0.1)
    a = p.parse_args(argv)
    with a.attackers.open() as f:
        cases = worst_cases(list(csv.DictReader(f)), a.tol)
    cells, tests = [], []
    for (env, std, method), agents in sorted(cases.items()):
        all_, kept = [v[0] for v in agents.values()], [v[1] for v in agents.values()]
        cells.append({"env": env, "std": std, "method": method, "agents": len(agents),
                      "attackers_dropped": sum(v[2] for v in agents.values()),
                      "agents_changed": sum(v[0] != v[1] for v in agents.values()),
                      "worst_mean_all": round(statistics.mean(all_), 3),
                      "worst_mean_within_budget": round(statistics.mean(kept), 3)})
    for (env, std, _), _agents in sorted(cases.items()):
        for x, y in PAIRS:
            if (env, std, x) not in cases or (env, std, y) not in cases:
                continue
            row = {"env": env, "std": std, "x": x, "y": y}
            for k, name in ((0, "all"), (1, "within_budget")):
                xs = [v[k] for v in cases[(env, std, x)].values()]
                ys = [v[k] for v in cases[(env, std, y)].values()]
                row[f"p_greater_{name}"] = round(one_sided_mwu(xs, ys)[0], 5)
            if row not in tests:
                tests.append(row)
    a.out.mkdir(parents=True, exist_ok=True)
    for name, table in (("attack_budget.csv", cells), ("attack_budget_tests.csv", tests)):
        with (a.out / name).open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(table[0]))
            w.writeheader()
            w.writerows(table)
    for row in tests:
        print(row)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
