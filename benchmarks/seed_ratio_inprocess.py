"""A seed group against one single-seed run, both in one process, batch by batch interleaved.

The ratio the seed-batching issue targets: aggregate frames per CPU-second of ``num_seeds=S``
over one single-seed run's frames per CPU-second (= S separate processes per core). On a VM
whose speed drifts by tens of percent within minutes, separate processes measured one after the
other (``seed_batching.py``) scatter by that much; here each repetition times one batch of the
single run, then one batch of the group, with ``time.process_time`` in the same process (one torch
thread), after one warm-up batch each, so both see the same machine.

    python benchmarks/seed_ratio_inprocess.py ALGO ENV S [S ...] --reps 5 --frames-per-batch 2048

Prints one JSON line per S: the per-repetition rates, the median of the per-repetition ratios and
the group's collection share (its ``time/collect`` over ``time/collect + time/update``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
import warnings


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("algo")
    p.add_argument("env")
    p.add_argument("seeds", type=int, nargs="+", help="group sizes S (> 1)")
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--frames-per-batch", type=int, default=2048)
    a = p.parse_args()
    warnings.filterwarnings("ignore")
    import torch

    from torchrl_tg.training.config import compose_config
    from torchrl_tg.training.seeds import build_group
    from torchrl_tg.training.trainer import from_config

    torch.set_num_threads(1)
    fpb = a.frames_per_batch

    def cfg(S: int, batches: int):
        return compose_config([f"env={a.env}", f"algo={a.algo}", f"collector.frames_per_batch={fpb}",
                               f"collector.total_frames={fpb * batches}", "logger=none",
                               "logger.progress_bar=false", "eval.episodes=1", "eval.max_steps=10",
                               "eval.interval=1000000000", "checkpoint_interval=1000000000", f"num_seeds={S}"])

    with tempfile.TemporaryDirectory() as tmp:
        single, _ = from_config(cfg(1, a.reps * len(a.seeds) + 2), f"{tmp}/single")
        single.step()
        for S in a.seeds:
            group, _, _ = build_group(cfg(S, a.reps + 2), f"{tmp}/group{S}")
            group.step()
            t_single, t_group, shares = [], [], []
            for _ in range(a.reps):
                c = time.process_time()
                single.step()
                t_single.append(time.process_time() - c)
                c = time.process_time()
                m = group.step()[0]
                t_group.append(time.process_time() - c)
                shares.append(m["time/collect"] / (m["time/collect"] + m["time/update"]))
            group.close()
            single_fps = [fpb / t for t in t_single]
            group_fps = [S * fpb / t for t in t_group]
            print(json.dumps({
                "env": a.env, "algo": a.algo, "S": S, "frames_per_batch": fpb, "reps": a.reps,
                "single_fps_per_core": [round(x, 1) for x in single_fps],
                "group_fps_per_core": [round(x, 1) for x in group_fps],
                "group_over_single_median": statistics.median(g / s for g, s in zip(group_fps, single_fps)),
                "group_collection_share_median": statistics.median(shares),
            }), flush=True)


if __name__ == "__main__":
    main()
