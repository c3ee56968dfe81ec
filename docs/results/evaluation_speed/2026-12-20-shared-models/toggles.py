"""The group path's two new parts toggled in one process, interleaved: raw ``env.step``, then
``run_group_episodes`` with (own models, per-slot MLP), (shared models, per-slot MLP) and
(shared models, stacked MLP), in a rotated order per repetition. The episodes must be identical in
every variant. Per variant and rep: wall seconds and the process's CPU seconds
(``time.process_time``: on a shared, loaded machine the CPU time the process itself spent is far
less noisy than wall time, though other processes still share the caches), and each variant's
steps per CPU second over the raw rate (also per CPU second) of the same rep.

    cd /tmp && OMP_NUM_THREADS=1 /work/main/.venv/bin/python toggles.py halfcheetah_v4 HalfCheetah-v4 5 6
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parents[4] / "benchmarks"))
import evaluation_speed  # noqa: E402

from torchrl_tg.envs.batched_step import BatchedMujocoStep  # noqa: E402
from torchrl_tg.evaluation import group_episodes  # noqa: E402
from torchrl_tg.evaluation.group_episodes import EnvPool, run_group_episodes  # noqa: E402
from torchrl_tg.training.config import compose_config  # noqa: E402
from torchrl_tg.training.factories import make_env, make_models  # noqa: E402

VARIANTS = ("own/per-slot", "shared/per-slot", "shared/stacked")


def main() -> None:
    torch.set_num_threads(1)
    name, env_id, episodes, reps = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    cfg = compose_config([f"env={name}"])
    env = make_env(cfg.env, seed=0)
    actors = []
    for s in range(15):
        torch.manual_seed(s)
        actors.append(make_models(cfg.algo, cfg.adversary, cfg.env, env).actor)
    env.close()
    env_cfg = OmegaConf.merge(cfg.env, {"noise": {"distribution": "gaussian", "std": 0.01}})
    for_envs, init = BatchedMujocoStep.for_envs.__func__, group_episodes._MeanActions.__init__

    def run(variant: str):
        shared, stacked = variant.startswith("shared"), variant.endswith("stacked")
        BatchedMujocoStep.for_envs = classmethod(
            lambda cls, envs, share_models=False: for_envs(cls, envs, share_models=shared))

        def init_(self, *a):
            init(self, *a)
            if not stacked:
                self._stacked = None

        group_episodes._MeanActions.__init__ = init_
        pool = EnvPool(env_cfg)  # built inside the timing, as evaluate() builds it
        t, c = time.perf_counter(), time.process_time()
        res = run_group_episodes(env_cfg, actors, [range(episodes)] * 15, lambda i: 1000 + i,
                                 max_steps=int(cfg.env.max_episode_steps or 1000), pool=pool)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        pool.close()
        return wall, cpu, res

    def raw_cpu_rate(steps: int = 20000) -> float:
        c = time.process_time()
        evaluation_speed.raw_rate(env_id, steps)
        return steps / (time.process_time() - c)

    walls = {v: [] for v in VARIANTS}
    cpus = {v: [] for v in VARIANTS}
    ratios = {v: [] for v in VARIANTS}
    reference = None
    for rep in range(reps):
        raw = raw_cpu_rate()
        order = VARIANTS[rep % 3:] + VARIANTS[:rep % 3]
        for v in order:
            wall, cpu, res = run(v)
            if reference is None:
                reference = res.episodes
            assert res.episodes == reference, v
            walls[v].append(wall)
            cpus[v].append(cpu)
            ratios[v].append(res.steps / cpu / raw)
        raw_after = raw_cpu_rate()
        print(f"rep {rep} order {order} raw {raw:.0f}/{raw_after:.0f} steps per CPU s, steps {res.steps}: "
              + ", ".join(f"{v} wall {walls[v][-1]:.1f} s cpu {cpus[v][-1]:.1f} s ({ratios[v][-1]:.3f}x raw)"
                          for v in VARIANTS), flush=True)
    for v in VARIANTS:
        print(f"{v}: median CPU {statistics.median(cpus[v]):.2f} s, group/raw per CPU s "
              f"{[round(r, 3) for r in ratios[v]]}, own/per-slot CPU / this CPU "
              f"{[round(a / b, 3) for a, b in zip(cpus[VARIANTS[0]], cpus[v])]}")


if __name__ == "__main__":
    main()
