"""``BatchedMujocoStep`` against a loop of gymnasium ``env.step`` calls, side by side.

For each env id and number of envs ``n``, one process builds ``n`` envs per side (``gym.make``,
seeded alike), gives each its checked first step, then per repetition steps both sides ``--steps``
times with the same pre-drawn random actions (resets on episode ends), loop first, then batched,
timed with ``time.process_time``. Prints one JSON line per configuration: the CPU microseconds per
env step of each side per repetition and the median ratio loop / batched.

    python benchmarks/batched_step.py --envs Hopper-v5,Walker2d-v5,HalfCheetah-v5 --n 1,8,16 --steps 500 --reps 5

``--envs all`` takes every env id ``BatchedMujocoStep`` serves (v4 and v5 of Hopper, Walker2d,
HalfCheetah, Ant, InvertedPendulum, Reacher); an id it declines is reported and skipped.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import warnings

import gymnasium as gym
import numpy as np

from torchrl_tg.envs.batched_step import BatchedMujocoStep

ALL = [f"{name}-{version}" for version in ("v4", "v5")
       for name in ("Hopper", "Walker2d", "HalfCheetah", "Ant", "InvertedPendulum", "Reacher")]


def _envs(env_id: str, n: int) -> list:
    envs = [gym.make(env_id) for _ in range(n)]
    for i, e in enumerate(envs):
        e.reset(seed=i)
        e.step(np.zeros(e.action_space.shape, np.float32))  # the passive checker's first step
    return envs


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--envs", default="Hopper-v5,Walker2d-v5,HalfCheetah-v5")
    p.add_argument("--n", default="1,8,16")
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--reps", type=int, default=5)
    a = p.parse_args()
    warnings.filterwarnings("ignore")
    for env_id in ALL if a.envs == "all" else a.envs.split(","):
        for n in (int(x) for x in a.n.split(",")):
            loop_envs, batched_envs = _envs(env_id, n), _envs(env_id, n)
            stepper = BatchedMujocoStep.for_envs(batched_envs)
            if stepper is None:
                print(json.dumps({"env": env_id, "n": n, "batched": "declined"}), flush=True)
                continue
            nu = loop_envs[0].action_space.shape[0]
            obs = np.empty((n, loop_envs[0].observation_space.shape[0]), np.float32)
            actions = np.random.default_rng(0).uniform(-1, 1, (a.steps, n, nu)).astype(np.float32)
            loop_us, batched_us = [], []
            for _ in range(a.reps):
                c = time.process_time()
                for t in range(a.steps):
                    for env, act in zip(loop_envs, actions[t]):
                        _, _, term, trunc, _ = env.step(act)
                        if term or trunc:
                            env.reset()
                loop_us.append((time.process_time() - c) / (a.steps * n) * 1e6)
                c = time.process_time()
                for t in range(a.steps):
                    _, term, trunc = stepper.step(actions[t], obs)
                    for i in np.flatnonzero(term | trunc):
                        batched_envs[i].reset()
                batched_us.append((time.process_time() - c) / (a.steps * n) * 1e6)
            print(json.dumps({
                "env": env_id, "n": n, "steps": a.steps, "reps": a.reps,
                "loop_us_per_env_step": [round(x, 1) for x in loop_us],
                "batched_us_per_env_step": [round(x, 1) for x in batched_us],
                "loop_over_batched_median": round(statistics.median(x / y for x, y in zip(loop_us, batched_us)), 3),
            }), flush=True)
            for e in loop_envs + batched_envs:
                e.close()


if __name__ == "__main__":
    main()
