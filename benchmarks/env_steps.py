"""Raw env steps/s with and without NoisyVelocity, side by side.

Measures, on one env with random actions and one torch thread:

1. raw gymnasium (``env.step`` / ``env.reset`` on done);
2. TorchRL ``GymEnv`` (``step_and_maybe_reset``, the collector's inner loop), and the same
   inside an empty ``TransformedEnv`` (TorchRL's wrapper cost alone, for reference);
3. ``GymEnv`` + ``NoisyVelocity(distribution="none")`` (the vanilla-PPO configuration);
4. ``GymEnv`` + ``NoisyVelocity(std, "gaussian")`` (DR-G) and 5. ``"uniform"`` (DR-U).

Each is run ``--reps`` times for ``--steps`` steps (after a warm-up); the median is reported with
its ratio to GymEnv and to raw gymnasium. Actions are pre-drawn so all variants step the same way.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/env_steps.py --env Hopper-v5 --steps 5000 --reps 5
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchrl.envs import Compose, GymEnv, TransformedEnv  # noqa: E402

from torchrl_tg.envs import NoisyVelocity  # noqa: E402


def bench_raw(env_id: str, actions: np.ndarray) -> float:
    env = gym.make(env_id)
    env.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return len(actions) / elapsed


def bench_torchrl(env_id: str, actions: torch.Tensor, transform=None) -> float:
    env = GymEnv(env_id)
    env.set_seed(0)
    if transform is not None:
        env = TransformedEnv(env, transform)
    td = env.reset()
    start = time.perf_counter()
    for a in actions:
        td["action"] = a
        _, td = env.step_and_maybe_reset(td)
    elapsed = time.perf_counter() - start
    env.close()
    return len(actions) / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--std", type=float, default=0.01)
    args = parser.parse_args()
    torch.set_num_threads(1)

    space = gym.make(args.env).action_space
    rng = np.random.default_rng(0)
    if isinstance(space, gym.spaces.Discrete):
        actions_np = rng.integers(space.n, size=args.steps)
        actions_t = torch.nn.functional.one_hot(torch.as_tensor(actions_np), space.n)
    else:
        actions_np = rng.uniform(space.low, space.high, size=(args.steps, *space.shape))
        actions_np = actions_np.astype(space.dtype)
        actions_t = torch.as_tensor(actions_np)

    variants = {
        "raw gymnasium": lambda: bench_raw(args.env, actions_np),
        "GymEnv": lambda: bench_torchrl(args.env, actions_t),
        "TransformedEnv(GymEnv, Compose())": lambda: bench_torchrl(args.env, actions_t, Compose()),
        "GymEnv+NoisyVelocity(none)": lambda: bench_torchrl(
            args.env, actions_t, NoisyVelocity(args.std, "none", seed=0)
        ),
        "GymEnv+NoisyVelocity(gaussian)": lambda: bench_torchrl(
            args.env, actions_t, NoisyVelocity(args.std, "gaussian", seed=0)
        ),
        "GymEnv+NoisyVelocity(uniform)": lambda: bench_torchrl(
            args.env, actions_t, NoisyVelocity(args.std, "uniform", seed=0)
        ),
    }
    for fn in variants.values():  # warm-up (imports, model compilation, allocator)
        fn()
    results = {name: [] for name in variants}
    for _ in range(args.reps):  # interleaved, so drift from other load hits all variants alike
        for name, fn in variants.items():
            results[name].append(fn())
    medians = {name: statistics.median(v) for name, v in results.items()}
    raw, gymenv = medians["raw gymnasium"], medians["GymEnv"]
    print(
        f"{args.env}: {args.steps} random-action steps x {args.reps} reps, "
        f"torch threads={torch.get_num_threads()}, median steps/s"
    )
    print(f"{'variant':36s} {'steps/s':>9s} {'min':>9s} {'max':>9s} {'/GymEnv':>8s} {'/raw':>7s}")
    for name, v in results.items():
        m = medians[name]
        print(f"{name:36s} {m:9.0f} {min(v):9.0f} {max(v):9.0f} {m / gymenv:8.2f} {m / raw:7.2f}")


if __name__ == "__main__":
    main()
