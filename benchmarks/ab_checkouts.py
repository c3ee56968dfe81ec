"""Training speed of two checkouts side by side: fresh ``train.py`` processes taking turns.

    git worktree add /tmp/before <commit>
    python benchmarks/ab_checkouts.py /tmp/before . --reps 3 --batches 4 --out docs/results/tg_cost/ab.jsonl

For each repetition and variant (PPO and TG-PPO on Hopper-v5, a single run and an 8-seed group;
``--variants`` picks others), each checkout's ``train.py`` trains ``--batches`` batches of 2,048
frames per seed in a fresh process (the order of the two checkouts alternates by repetition, so
drift cancels), and the steady rate is the median over batches after the first of the loop's own
``time/fps`` (single runs) or ``time/group_fps`` (groups). Single runs also give the collection and
update rates (``time/collect`` and ``time/update``: 2,048 frames over each phase's seconds, medians over
the same batches). Prints per variant each checkout's median and the per-repetition ratio new / old,
and appends JSON lines to ``--out``.

Variants: ``ppo``, ``tg_ppo``, ``tg_ppo@nominal`` (adversary.collection=nominal), each at 1 x 2048 or
with `` 8x256`` (``collector=vector8``), on Hopper-v5, or with the ``halfcheetah:`` prefix on
HalfCheetah-v5; ``ppo S=8`` and ``tg_ppo S=8`` are 8-seed groups (1 x 2048 each).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

_ALGOS = {"ppo": ["algo=ppo"], "tg_ppo": ["algo=tg_ppo"],
          "tg_ppo@nominal": ["algo=tg_ppo", "adversary.collection=nominal"]}
VARIANTS = {
    f"{env_prefix}{algo}{layout_name}": [f"env={env}", *overrides, *layout]
    for env_prefix, env in (("", "hopper"), ("halfcheetah:", "halfcheetah"))
    for algo, overrides in _ALGOS.items()
    for layout_name, layout in (("", []), (" 8x256", ["collector=vector8"]))
}
VARIANTS.update({
    "ppo S=8": ["env=hopper", "algo=ppo", "num_seeds=8"],
    "tg_ppo S=8": ["env=hopper", "algo=tg_ppo", "num_seeds=8"],
})
DEFAULT_VARIANTS = ("ppo", "tg_ppo", "ppo S=8", "tg_ppo S=8")

#: (checkout, variant) -> [(collection frames/s, update frames/s)] of the single runs
SPLITS: dict[tuple[str, str], list[tuple[float, float]]] = {}


def steady_rate(checkout: Path, overrides: list[str], batches: int) -> float:
    """Median frames/s over the batches after the first, from the run's own time/ logs."""
    group = any(o.startswith("num_seeds=") and o != "num_seeds=1" for o in overrides)
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, str(checkout / "train.py"), *overrides, f"collector.total_frames={2048 * batches}",
               "eval.interval=100000000", "eval.episodes=1", "eval.max_steps=10", "checkpoint_interval=100000000",
               "logger=csv", "logger.progress_bar=false", f"hydra.run.dir={tmp}/run"]
        out = subprocess.run(cmd, capture_output=True, text=True, cwd=checkout,
                             env={**os.environ, "OMP_NUM_THREADS": "1"})
        if out.returncode != 0:
            raise RuntimeError(f"{checkout}: {' '.join(overrides)} failed:\n{out.stderr[-2000:]}")
        name = "group_fps" if group else "fps"
        (path, *_) = sorted(Path(tmp, "run").glob(f"**/scalars/time/{name}.csv"))
        rates = [float(line.split(",")[1]) for line in path.read_text().split()[1:]]
        if not group:
            phases = []
            for phase in ("collect", "update"):
                (p, *_) = sorted(Path(tmp, "run").glob(f"**/scalars/time/{phase}.csv"))
                seconds = [float(line.split(",")[1]) for line in p.read_text().split()[1:]]
                phases.append(2048 / statistics.median(seconds))
            SPLITS.setdefault((str(checkout), " ".join(overrides)), []).append(tuple(phases))
        return statistics.median(rates)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("old", type=Path)
    p.add_argument("new", type=Path)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--batches", type=int, default=4)
    p.add_argument("--variants", default=",".join(DEFAULT_VARIANTS), help=f"comma list of {list(VARIANTS)}")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    trees = {"old": a.old.resolve(), "new": a.new.resolve()}
    rates: dict[str, dict[str, list[float]]] = {}
    for rep in range(a.reps):
        for variant in a.variants.split(","):
            order = list(trees) if rep % 2 == 0 else list(reversed(trees))
            for name in order:
                v = steady_rate(trees[name], VARIANTS[variant], a.batches)
                rates.setdefault(variant, {}).setdefault(name, []).append(v)
                print(f"rep {rep} {variant:12s} {name}: {v:,.0f} frames/s", flush=True)
    for variant, per in rates.items():
        ratios = [n / o for n, o in zip(per["new"], per["old"])]
        result = {"variant": variant, "old": str(trees["old"]), "new": str(trees["new"]), "rates": per,
                  "ratio_new_over_old": ratios, "median_ratio": statistics.median(ratios)}
        split = {name: SPLITS.get((str(tree), " ".join(VARIANTS[variant]))) for name, tree in trees.items()}
        if all(split.values()):
            result["collect_update_fps"] = split
        print(f"{variant:12s} old {statistics.median(per['old']):,.0f}  new {statistics.median(per['new']):,.0f}  "
              f"new/old {[round(r, 2) for r in ratios]} median {statistics.median(ratios):.2f}")
        for name, rows in split.items():
            if rows:
                print(f"{'':12s} {name} collect {statistics.median(r[0] for r in rows):,.0f}  "
                      f"update {statistics.median(r[1] for r in rows):,.0f} frames/s")
        if a.out:
            with open(a.out, "a") as f:
                f.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
