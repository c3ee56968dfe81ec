"""A seed group against one single-seed run, both in one process, batch by batch interleaved.

The ratio the seed-batching issue targets: aggregate frames per CPU-second of ``num_seeds=S``
over one single-seed run's frames per CPU-second (= S separate processes per core). On a VM
whose speed drifts by tens of percent within minutes, separate processes measured one after the
other (``seed_batching.py``) scatter by that much; here each repetition times one batch of the
single run, then one batch of the group, with ``time.process_time`` in the same process (one torch
thread), after one warm-up batch each, so both see the same machine.

    python benchmarks/seed_ratio_inprocess.py ALGO ENV S [S ...] --reps 5 --frames-per-batch 2048

Prints one JSON line per S: the per-repetition rates, the median of the per-repetition ratios and
the group's collection share (its ``time/collect`` over ``time/collect + time/update``). Each
repetition also times raw stepping: the same number of bare gymnasium envs (``S x num_envs``,
the env id of the config) stepped ``frames_per_batch`` times with fixed random actions, no policy,
no noise, no buffers. From it come the group collection's fraction of the raw rate and two bounds
on the ratio: ``bound_raw_only`` (a group that cost only raw stepping) and ``bound_raw_plus_update``
(collection at the raw rate, the update as measured). Raw stepping is timed twice: one
``env.step`` per env (gymnasium's own loop), and, where it applies, through
:class:`~torchrl_tg.envs.batched_step.BatchedMujocoStep` (what the collector itself now uses for
Hopper, Walker2d and HalfCheetah): ``bound_batched_plus_update`` is the limit for that collector.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
import warnings

from seed_configs import group_overrides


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

    from torchrl_tg.training.build import build_group, from_config
    from torchrl_tg.training.config import compose_config

    torch.set_num_threads(1)
    fpb = a.frames_per_batch

    def cfg(S: int, batches: int):
        return compose_config(group_overrides(a.env, a.algo, fpb, batches=batches, num_seeds=S))

    with tempfile.TemporaryDirectory() as tmp:
        single, _ = from_config(cfg(1, a.reps * len(a.seeds) + 2), f"{tmp}/single")
        single.step()
        env_id = cfg(1, 1).env.id
        for S in a.seeds:
            group, _, _ = build_group(cfg(S, a.reps + 2), f"{tmp}/group{S}")
            group.step()
            raw = RawStepping(env_id, len(group.collector.envs), fpb // group.collector.per_seed_envs)
            t_single, t_group, t_raw, t_batched, shares, t_collect, t_update = [], [], [], [], [], [], []
            for _ in range(a.reps):
                c = time.process_time()
                single.step()
                t_single.append(time.process_time() - c)
                c = time.process_time()
                m = group.step()[0]
                t_group.append(time.process_time() - c)
                t_raw.append(raw.time())
                t_batched.append(raw.time_batched())
                shares.append(m["time/collect"] / (m["time/collect"] + m["time/update"]))
                # the phases' wall times, scaled to the batch's CPU time (one thread: nearly equal)
                wall = m["time/collect"] + m["time/update"]
                t_collect.append(t_group[-1] * m["time/collect"] / wall)
                t_update.append(t_group[-1] * m["time/update"] / wall)
            group.close()
            raw.close()
            frames = S * fpb
            single_fps = [fpb / t for t in t_single]
            group_fps = [frames / t for t in t_group]
            raw_fps = [frames / t for t in t_raw]
            print(json.dumps({
                "env": a.env, "algo": a.algo, "S": S, "frames_per_batch": fpb, "reps": a.reps,
                "single_fps_per_core": [round(x, 1) for x in single_fps],
                "group_fps_per_core": [round(x, 1) for x in group_fps],
                "raw_stepping_fps_per_core": [round(x, 1) for x in raw_fps],
                "group_over_single_median": statistics.median(g / s for g, s in zip(group_fps, single_fps)),
                "group_collection_share_median": statistics.median(shares),
                "collection_over_raw_median": statistics.median(r / c for r, c in zip(t_raw, t_collect)),
                "bound_raw_only_median": statistics.median(
                    (ts / fpb) / (tr / frames) for ts, tr in zip(t_single, t_raw)),
                "bound_raw_plus_update_median": statistics.median(
                    (ts / fpb) / ((tr + tu) / frames) for ts, tr, tu in zip(t_single, t_raw, t_update)),
                **({} if None in t_batched else {
                    "batched_stepping_fps_per_core": [round(frames / t, 1) for t in t_batched],
                    "collection_over_batched_stepping_median": statistics.median(
                        r / c for r, c in zip(t_batched, t_collect)),
                    "bound_batched_plus_update_median": statistics.median(
                        (ts / fpb) / ((tb + tu) / frames) for ts, tb, tu in zip(t_single, t_batched, t_update)),
                }),
            }), flush=True)


class RawStepping:
    """``num_envs`` bare gymnasium envs stepped ``steps`` times each with fixed random actions."""

    def __init__(self, env_id: str, num_envs: int, steps: int) -> None:
        import gymnasium as gym

        self.envs = [gym.make(env_id) for _ in range(num_envs)]
        for i, env in enumerate(self.envs):
            env.reset(seed=i)
        space = self.envs[0].action_space
        space.seed(0)
        self.actions = [[space.sample() for _ in range(num_envs)] for _ in range(min(steps, 64))]
        self.steps = steps

    def time(self) -> float:
        """CPU seconds of one pass: ``steps`` steps of every env (resets included)."""
        envs, actions = self.envs, self.actions
        c = time.process_time()
        for t in range(self.steps):
            acts = actions[t % len(actions)]
            for env, act in zip(envs, acts):
                _, _, term, trunc, _ = env.step(act)
                if term or trunc:
                    env.reset()
        return time.process_time() - c

    def time_batched(self) -> float | None:
        """The same pass through :class:`BatchedMujocoStep` (``None`` where it does not apply)."""
        import numpy as np

        from torchrl_tg.envs.batched_step import BatchedMujocoStep

        stepper = BatchedMujocoStep.for_envs(self.envs)
        if stepper is None:
            return None
        envs = self.envs
        actions = [np.stack(a) for a in self.actions]
        obs = np.empty((len(envs), envs[0].observation_space.shape[0]), np.float32)
        c = time.process_time()
        for t in range(self.steps):
            _, term, trunc = stepper.step(actions[t % len(actions)], obs)
            for i in np.flatnonzero(term | trunc):
                envs[i].reset()
        return time.process_time() - c

    def close(self) -> None:
        for env in self.envs:
            env.close()


if __name__ == "__main__":
    main()
