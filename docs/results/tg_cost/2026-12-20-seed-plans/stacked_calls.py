"""Per-call CPU time of the stacked actor and adversary: usual calls vs per-rollout plans.

S seeds, n envs each, the project's Gaussian actor and adversary on one normaliser per seed
(tests/test_seed_rollout_plans.py's member stand-ins, so run it from the repository root); the
collector's per-step order (actor, then adversary on the step's inputs), 2,000 calls per mode,
3 rounds alternating usual / plans, CPU time of this thread (``thread_time_ns``).

    OMP_NUM_THREADS=1 python docs/results/tg_cost/2026-12-20-seed-plans/stacked_calls.py 8 1
"""

from __future__ import annotations

import contextlib
import sys
import time

import torch

sys.path.insert(0, "tests")
from test_seed_rollout_plans import _seed_models  # noqa: E402

from torchrl_tg.collectors.seeds import SeedRNG, StackedActor, StackedAdversary  # noqa: E402
from torchrl_tg.collectors.vector import _StepInputs  # noqa: E402


def main() -> None:
    torch.set_num_threads(1)
    S, n = int(sys.argv[1]), int(sys.argv[2])
    members, _ = _seed_models(S)
    for m in members:
        m.num_envs = n
    rng = SeedRNG.from_seeds(range(S))
    actor, adv = StackedActor.from_actors(members, rng), StackedAdversary.from_members(members, rng)
    obs = torch.randn(S * n, 11)

    def run(plans: bool, reps: int = 2000) -> tuple[float, float]:
        ta = tw = 0
        with contextlib.ExitStack() as stack:
            stack.enter_context(torch.no_grad())
            stack.enter_context(actor.frozen() if plans else actor.cache.frozen())
            stack.enter_context(adv.frozen(normalized_key="observation_normalized") if plans else adv.cache.frozen())
            for _ in range(reps):
                t0 = time.thread_time_ns()
                out = actor(obs if n == 1 else obs.reshape(S, n, -1))
                flat = out if n == 1 else {k: v.reshape(S * n, *v.shape[2:]) for k, v in out.items()}
                t1 = time.thread_time_ns()
                adv(_StepInputs(obs.numpy(), obs.numpy(), flat, False))
                t2 = time.thread_time_ns()
                ta += t1 - t0
                tw += t2 - t1
        return ta / reps / 1e3, tw / reps / 1e3

    for _ in range(3):
        for plans in (False, True):
            a, w = run(plans)
            print(f"S={S} n={n} plans={plans}: actor {a:.1f} us, adversary {w:.1f} us")


if __name__ == "__main__":
    main()
