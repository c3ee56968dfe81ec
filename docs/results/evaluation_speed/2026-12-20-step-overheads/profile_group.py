"""cProfile of one group evaluation (prof_head.txt: the old package, prof_new.txt: the new one).

    cd /tmp && PYTHONPATH=<checkout> OMP_NUM_THREADS=1 .venv/bin/python profile_group.py 4 > prof.txt

The runs: a copy of the MuJoCo campaign's hopper_v4/tg_thesis group (15 trained agents) in
/tmp/evspeed/tg_thesis; N episodes per agent at Gaussian std 0.01.
"""

from __future__ import annotations

import cProfile
import pstats
import sys
import tempfile

import torch

from torchrl_tg.evaluation import EvaluationConfig
from torchrl_tg.evaluation.evaluate import evaluate


def main() -> None:
    torch.set_num_threads(1)
    episodes = int(sys.argv[1]) if len(sys.argv) > 1 else 4
    cfg = EvaluationConfig(episodes=episodes, noise=["gaussian"], stds=[0.01], seed=12345)
    with tempfile.TemporaryDirectory() as out:
        profile = cProfile.Profile()
        profile.enable()
        evaluate("/tmp/evspeed/tg_thesis", cfg, out=out, log=lambda _: None, group=True)
        profile.disable()
    stats = pstats.Stats(profile)
    stats.sort_stats("tottime").print_stats(30)
    stats.sort_stats("cumtime").print_stats(40)


if __name__ == "__main__":
    main()
