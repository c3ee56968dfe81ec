"""Raw ``env.step`` against its ``mj_step(nstep=frame_skip)`` + ``mj_rnePostConstraint`` alone, per env.

    cd /tmp && OMP_NUM_THREADS=1 .venv/bin/python raw_vs_mj_step.py
    # at load ~6 (21:38 UTC): Hopper-v4 raw 311 us, mj 176 us (1.77); HalfCheetah-v4 105 / 73 (1.43);
    # Walker2d-v4 295 / 238 (1.24)
"""

from __future__ import annotations

import time

import gymnasium as gym
import mujoco


def main() -> None:
    for env_id in ("Hopper-v4", "HalfCheetah-v4", "Walker2d-v4"):
        env = gym.make(env_id)
        env.reset(seed=0)
        env.action_space.seed(0)
        actions = [env.action_space.sample() for _ in range(1000)]
        n = 5000
        t = time.perf_counter()
        for k in range(n):
            _, _, terminated, truncated, _ = env.step(actions[k % 1000])
            if terminated or truncated:
                env.reset()
        raw = (time.perf_counter() - t) / n
        base = env.unwrapped
        t = time.perf_counter()
        for k in range(n):
            base.data.ctrl[:] = actions[k % 1000]
            mujoco.mj_step(base.model, base.data, nstep=base.frame_skip)
            mujoco.mj_rnePostConstraint(base.model, base.data)
        mj = (time.perf_counter() - t) / n
        print(env_id, f"raw {raw * 1e6:.0f} us  mj {mj * 1e6:.0f} us  raw/mj {raw / mj:.2f}")


if __name__ == "__main__":
    main()
