"""cProfile of one group evaluation of 15 untrained agents (prof_hc.txt: HalfCheetah-v4, 10 episodes).

    cd /tmp && PYTHONPATH=<checkout> OMP_NUM_THREADS=1 .venv/bin/python profile_untrained.py halfcheetah_v4 10
"""

from __future__ import annotations

import cProfile
import pstats
import sys
import tempfile
from pathlib import Path

import torch

from torchrl_tg.evaluation import EvaluationConfig
from torchrl_tg.evaluation.evaluate import evaluate

sys.path.insert(0, str(Path(__file__).resolve().parents[4] / "benchmarks"))
import evaluation_speed  # noqa: E402


def main() -> None:
    torch.set_num_threads(1)
    name, episodes = sys.argv[1], int(sys.argv[2])
    with tempfile.TemporaryDirectory() as tmp:
        runs = evaluation_speed.untrained_runs(name, Path(tmp) / name, seeds=range(15))
        cfg = EvaluationConfig(episodes=episodes, noise=["gaussian"], stds=[0.01], seed=12345)
        with tempfile.TemporaryDirectory() as out:
            profile = cProfile.Profile()
            profile.enable()
            evaluate(runs, cfg, out=out, log=lambda _: None, group=True)
            profile.disable()
    stats = pstats.Stats(profile)
    stats.sort_stats("tottime").print_stats(25)
    stats.sort_stats("cumtime").print_stats(25)


if __name__ == "__main__":
    main()
