"""The group path's pool size (run_group_episodes' max_envs) against the evaluation's speed.

    cd /tmp && PYTHONPATH=<checkout> OMP_NUM_THREADS=1 .venv/bin/python pool_size.py 32,64,128 \
        Hopper-v4,HalfCheetah-v4,Walker2d-v4

Each (env, max_envs): one full evaluate() (group path) beside raw single-env stepping measured
once per env before; the hash of episodes.csv (runs' folder removed) shows that the pool size
changes no number.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import torch

from torchrl_tg.evaluation import group_episodes

sys.path.insert(0, str(Path(__file__).resolve().parents[4] / "benchmarks"))
import evaluation_speed as bench  # noqa: E402


def main() -> None:
    torch.set_num_threads(1)
    sizes = [int(x) for x in sys.argv[1].split(",")]
    wanted = sys.argv[2].split(",")
    defaults = group_episodes.run_group_episodes.__wrapped__.__kwdefaults__
    with tempfile.TemporaryDirectory() as tmp:
        jobs = [("Hopper-v4", lambda: Path("/tmp/evspeed/tg_thesis"), 10),
                ("HalfCheetah-v4", lambda: bench.untrained_runs("halfcheetah_v4", Path(tmp) / "hc", seeds=range(15)), 10),
                ("Walker2d-v4", lambda: bench.untrained_runs("walker2d_v4", Path(tmp) / "w", seeds=range(15)), 50)]
        for env_id, make_runs, episodes in jobs:
            if env_id not in wanted:
                continue
            runs = make_runs()
            raw = bench.raw_rate(env_id, 5000)
            for n in sizes:
                defaults["max_envs"] = n
                wall, steps, text = bench.timed_evaluate(runs, episodes, True, 0.01)
                print(env_id, n, f"wall {wall:.1f} s, steps {steps}, group/raw {steps / wall / raw:.3f}",
                      hash(text.replace(str(runs), "")), flush=True)


if __name__ == "__main__":
    main()
