"""One seed group's collection step, split into the batched policy call, env stepping and the rest.

    python docs/results/seed_batching/step_parts.py ALGO S ENV [REPS]

Per repetition: one whole ``rollout()`` of the group (per step: its wall time over the batch's
steps), then 256 calls of the group's policy on the carried observations, then 256 steps of its
``S x num_envs`` envs with those actions (what the loop steps with alone: the
:class:`~torchrl_tg.envs.batched_step.BatchedMujocoStep` where it applies, else the gymnasium
``env.step`` calls; resets on episode ends); "rest" is the step minus the two (noise draw, perturbation, buffers, bookkeeping). The
parts are timed apart from the loop, so caches are warmer than inside it: read them as shares.
With ``collection=adversarial`` the stacked adversary's call is also timed alone (part of "rest").
"""

import sys
import tempfile
import time
import warnings

import numpy as np
import torch

from torchrl_tg.training.build import build_group
from torchrl_tg.training.config import compose_config


def main() -> None:
    warnings.filterwarnings("ignore")
    algo, S, env = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    reps = int(sys.argv[4]) if len(sys.argv) > 4 else 3
    torch.set_num_threads(1)
    fpb = 2048
    cfg = compose_config([f"env={env}", f"algo={algo}", f"collector.frames_per_batch={fpb}",
                          f"collector.total_frames={fpb * 4}", "logger=none", "logger.progress_bar=false",
                          "eval.episodes=1", "eval.max_steps=10", "eval.interval=1000000000",
                          "checkpoint_interval=1000000000", f"num_seeds={S}"])
    clock = time.perf_counter
    with tempfile.TemporaryDirectory() as tmp:
        group, _, _ = build_group(cfg, tmp)
        group.step()
        col = group.collector
        steps = fpb // col.per_seed_envs
        for _ in range(reps):
            c = clock()
            col.rollout()
            step = (clock() - c) / steps
            obs = torch.from_numpy(col._obs.copy())
            with torch.no_grad():
                c = clock()
                for _ in range(256):
                    out = col._policy_outputs(obs)
                policy = (clock() - c) / 256
                adversary = ""
                if col.stacked_adversary is not None:  # collection=adversarial: the noise source's call
                    inputs = {"observation": obs, "nominal_observation": obs, **out}
                    c = clock()
                    for _ in range(256):
                        col.stacked_adversary(inputs)
                    adversary = f"; the stacked adversary's call alone {(clock() - c) / 256 * 1e3:.3f} ms"
            action = out["action"]
            if col.discrete:
                actions = action.reshape(-1).tolist()
            else:
                actions = (action if col._low is None else action.clamp(col._low, col._high)).reshape(len(col.envs), -1).numpy()
            stepper, _ = col._batched_stepper()
            c = clock()
            if stepper is not None:  # what the loop steps with: BatchedMujocoStep
                buf = np.empty((len(col.envs), col.obs_dim), np.float32)
                for _ in range(256):
                    _, term, trunc = stepper.step(actions, buf)
                    for i in np.flatnonzero(term | trunc):
                        col.envs[i].reset()
            else:
                for _ in range(256):
                    for e, a in zip(col.envs, actions):
                        _, _, term, trunc, _ = e.step(a)
                        if term or trunc:
                            e.reset()
            envs = (clock() - c) / 256
            what = "batched step" if stepper is not None else "env.step"
            print(f"{env} {algo} S={S}: step {step * 1e3:.3f} ms = policy {policy * 1e3:.3f} ({policy / step:.0%}) "
                  f"+ {what} x{len(col.envs)} {envs * 1e3:.3f} ({envs / step:.0%}) + rest {(step - policy - envs) * 1e3:.3f} "
                  f"({(step - policy - envs) / step:.0%}){adversary}", flush=True)
        group.close()


if __name__ == "__main__":
    main()
