"""``mj_step`` per env when N envs are stepped in turn, each with its own MjModel or one shared.

    cd /tmp && OMP_NUM_THREADS=1 .venv/bin/python mj_cache.py HalfCheetah-v4
    # at load ~6.6 (21:26 UTC), us per step, own models / one shared model:
    # N=1 116 / 104, N=8 106 / 100, N=32 105 / 102, N=128 137 / 108
"""

from __future__ import annotations

import sys
import time

import gymnasium as gym
import mujoco
import numpy as np


def main() -> None:
    env_id = sys.argv[1]
    made = [gym.make(env_id) for _ in range(128)]
    for i, e in enumerate(made):
        e.reset(seed=i)
    bases = [e.unwrapped for e in made]
    actions = np.random.default_rng(0).uniform(-0.3, 0.3, (64, made[0].action_space.shape[0])).astype(np.float32)
    skip = bases[0].frame_skip
    for n in (1, 8, 32, 128):
        envs = bases[:n]
        reps = max(1, 6000 // n)
        times = []
        for shared in (None, bases[0].model):
            if shared is not None:
                for e in envs:
                    mujoco.mj_resetData(shared, e.data)
            t = time.perf_counter()
            for k in range(reps):
                for e in envs:
                    model = e.model if shared is None else shared
                    e.data.ctrl[:] = actions[k % 64]
                    mujoco.mj_step(model, e.data, nstep=skip)
                    mujoco.mj_rnePostConstraint(model, e.data)
            times.append((time.perf_counter() - t) / (reps * n))
        print(env_id, n, f"own models {times[0] * 1e6:.0f} us/step, one shared model {times[1] * 1e6:.0f} us/step")


if __name__ == "__main__":
    main()
