"""Cost of TransitionAdversary.forward's input checks (issue 26, item 5) on a [15, 64, F] batch.

    .venv/bin/python benchmarks/adversary_input_checks.py

Times the forward with its checks against the same forward without them (interleaved reps, median
ratio) and the two checks alone (the finite test of the observation and of the noise), for a
Hopper-sized adversary (observation 11, action 3, 6 velocity dims). One thread.
"""

from __future__ import annotations

import statistics
import time

import torch
from tensordict import TensorDict

from torchrl_tg.modules import make_transition_adversary
from torchrl_tg.modules.adversary import TransitionAdversary, _all_finite


def _unchecked(self, tensordict):
    """forward without the finite and shape checks (the same outputs)."""
    keys = self._tensor_keys
    logits = self.logits(tensordict)
    dist = self.dist_from_logits(logits)
    tensordict.set(keys.logits, logits)
    tensordict.set(keys.kl, dist.kl_to_nominal().sum(-1, keepdim=True))
    noise = tensordict.get(keys.noise)
    per_dim = dist.log_ratio(noise)
    nominal = dist.nominal_log_prob(noise).sum(-1, keepdim=True)
    log_ratio = per_dim.sum(-1, keepdim=True)
    tensordict.set(keys.log_ratio_per_dim, per_dim)
    tensordict.set(keys.log_ratio, log_ratio)
    tensordict.set(keys.nominal_log_prob, nominal)
    tensordict.set(keys.log_prob, nominal + log_ratio)
    return tensordict


def main() -> None:
    torch.set_num_threads(1)
    adv = make_transition_adversary(11, 3, velocity_dim=6, std=0.01)
    td = TensorDict(observation=torch.randn(15, 64, 11), action=torch.randn(15, 64, 3), batch_size=[15, 64])
    td["next", "transition_noise"] = 0.01 * torch.randn(15, 64, 6)

    def per_call(fn, n=50):
        t = time.perf_counter()
        for _ in range(n):
            fn(adv, td)
        return (time.perf_counter() - t) / n

    for fn in (TransitionAdversary.forward, _unchecked):
        per_call(fn, 10)
    checked, unchecked, ratios = [], [], []
    for _ in range(15):
        a, b = per_call(TransitionAdversary.forward), per_call(_unchecked)
        checked.append(a)
        unchecked.append(b)
        ratios.append(a / b)
    obs, noise = td["observation"], td["next", "transition_noise"]
    t = time.perf_counter()
    for _ in range(2000):
        _all_finite(obs)
        _all_finite(noise)
    checks = (time.perf_counter() - t) / 2000
    t = time.perf_counter()
    for _ in range(2000):
        bool(torch.isfinite(obs).all())
        bool(torch.isfinite(noise).all())
    isfinite = (time.perf_counter() - t) / 2000
    base = statistics.median(unchecked)
    print(f"forward with checks {statistics.median(checked) * 1e3:.2f} ms, without {base * 1e3:.2f} ms, "
          f"median ratio {statistics.median(ratios):.3f} [{min(ratios):.3f}, {max(ratios):.3f}]")
    print(f"the two checks alone: {checks * 1e6:.0f} us = {checks / base:.2%} of the forward "
          f"(isfinite().all() instead: {isfinite * 1e6:.0f} us = {isfinite / base:.2%})")


if __name__ == "__main__":
    main()
