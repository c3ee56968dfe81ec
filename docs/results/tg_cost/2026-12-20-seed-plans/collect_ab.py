"""A seed group's collection with and without its per-rollout plans, in one process, interleaved.

Builds the group trainer of ``env=hopper algo=<algo> num_seeds=S`` (``build_group``), then times
whole ``SeedGroupCollector.rollout`` calls (2,048 frames per seed) alternating plans on / off
(off: ``_StackedGaussianPlan.build`` and ``_StackedSamplingPlan.build`` return ``None``, which is
the usual stacked call the commit before had), the order swapped every round. CPU seconds of the
process (``time.process_time``; one thread) and wall seconds per rollout.

    OMP_NUM_THREADS=1 python collect_ab.py --algo tg_ppo --seeds 8 --rounds 4
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import torch

from torchrl_tg.collectors import seeds as seeds_mod
from torchrl_tg.training.build import build_group
from torchrl_tg.training.config import compose_config


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--algo", default="tg_ppo")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--frames", type=int, default=2048)
    args = p.parse_args()
    torch.set_num_threads(1)
    cfg = compose_config(["env=hopper", f"algo={args.algo}", f"num_seeds={args.seeds}",
                          f"collector.frames_per_batch={args.frames}", "logger=none", "logger.progress_bar=false"])
    builds = (seeds_mod._StackedGaussianPlan.build, seeds_mod._StackedSamplingPlan.build)
    with tempfile.TemporaryDirectory() as tmp:
        group, _, _ = build_group(cfg, tmp)
        col = group.collector
        col.rollout()  # warm-up (first env steps checked, buffers made)
        times = {True: [], False: []}
        for r in range(args.rounds):
            for plans in ((True, False) if r % 2 else (False, True)):
                if plans:
                    seeds_mod._StackedGaussianPlan.build, seeds_mod._StackedSamplingPlan.build = builds
                else:
                    seeds_mod._StackedGaussianPlan.build = classmethod(lambda cls, a: None)
                    seeds_mod._StackedSamplingPlan.build = classmethod(lambda cls, a, k=None: None)
                c0, w0 = time.process_time(), time.perf_counter()
                col.rollout()
                times[plans].append((time.process_time() - c0, time.perf_counter() - w0))
        seeds_mod._StackedGaussianPlan.build, seeds_mod._StackedSamplingPlan.build = builds
        col.shutdown()
    frames = args.frames * args.seeds
    for plans in (False, True):
        cpu = [c for c, _ in times[plans]]
        wall = [w for _, w in times[plans]]
        print(f"{args.algo} S={args.seeds} plans={'on ' if plans else 'off'}: CPU s per rollout "
              f"{' '.join(f'{c:.2f}' for c in cpu)} (median {statistics.median(cpu):.2f}; "
              f"{frames / statistics.median(cpu):,.0f} frames per CPU-s), wall median {statistics.median(wall):.2f}")
    ratios = [off[0] / on[0] for on, off in zip(times[True], times[False])]
    print(f"{args.algo} S={args.seeds}: CPU off/on per round {' '.join(f'{x:.3f}' for x in ratios)}, "
          f"median {statistics.median(ratios):.3f}")


if __name__ == "__main__":
    main()
