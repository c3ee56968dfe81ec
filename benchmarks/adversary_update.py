"""The adversary's cell log-probabilities in the TG-PPO update: ``log_softmax`` vs ``logits - logsumexp``.

One process, one seed group (TG-PPO default, Hopper-v5 by default), one collected and prepared batch;
the group's update (10 epochs x 32 minibatches) is timed on copies of that batch with
``TransitionAdversary.cell_log_probs`` swapped between the two forms, alternating the order rep by
rep so that drift cancels. Prints the per-repetition ratio old/new and its median, and appends a
JSON line to ``--out``.

    python benchmarks/adversary_update.py --seeds 15 --reps 6 --out docs/results/tg_cost/adversary_update.jsonl
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=15)
    p.add_argument("--env", default="hopper")
    p.add_argument("--reps", type=int, default=6)
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    warnings.filterwarnings("ignore")
    import torch

    from torchrl_tg.modules.adversary import TransitionAdversary
    from torchrl_tg.training.build import build_group
    from torchrl_tg.training.config import compose_config

    torch.set_num_threads(1)
    forms = {"log_softmax": staticmethod(lambda logits: torch.log_softmax(logits, -1)),
             "logsumexp": TransitionAdversary.__dict__["cell_log_probs"]}
    cfg = compose_config([f"env={a.env}", "algo=tg_ppo", f"num_seeds={a.seeds}", "logger=none",
                          "logger.progress_bar=false", "eval.interval=100000000", "collector.total_frames=100000"])
    group, _, _ = build_group(cfg, tempfile.mkdtemp())
    batches = group.collect()
    group.prepare(batches)
    times: dict[str, list[float]] = {k: [] for k in forms}
    try:
        for rep in range(a.reps):
            for name in (list(forms) if rep % 2 == 0 else list(reversed(forms))):
                TransitionAdversary.cell_log_probs = forms[name]
                copy = [b.clone() for b in batches]
                tic = time.perf_counter()
                group.update(copy)
                times[name].append(time.perf_counter() - tic)
    finally:
        TransitionAdversary.cell_log_probs = forms["logsumexp"]
        group.close()
    ratios = [o / n for o, n in zip(times["log_softmax"], times["logsumexp"])]
    # the operation alone, on the update's minibatch logits shape, alternating call by call
    d, k = group.members[0].loss.adversary_network.velocity_dim, 9
    logits = torch.randn(a.seeds, 64, d, k, requires_grad=True)
    op = {name: [] for name in forms}
    for i in range(400):
        for name in (list(forms) if i % 2 == 0 else list(reversed(forms))):
            fn = forms[name].__func__
            tic = time.perf_counter()
            fn(logits).sum().backward()
            op[name].append(time.perf_counter() - tic)
    op_ratio = statistics.median(op["log_softmax"]) / statistics.median(op["logsumexp"])
    result = {"env": a.env, "seeds": a.seeds, "reps": a.reps, "seconds": times,
              "ratio_old_over_new": ratios, "median_ratio": statistics.median(ratios),
              "op_us": {k: 1e6 * statistics.median(v) for k, v in op.items()}, "op_ratio": op_ratio}
    print(json.dumps(result))
    if a.out:
        with open(a.out, "a") as f:
            f.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
