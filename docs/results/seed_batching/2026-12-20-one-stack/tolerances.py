"""The differences behind the tolerances of tests/test_seeds.py and tests/test_stacked.py.

Seed groups run their networks as batched matrix products over the seeds (``modules/stacked.py``),
which round differently from each single run's ``F.linear`` in the last bits. This measures, on
this machine, the largest differences against the per-seed references the tests use:

1. ``StackedHead`` on ``SeedParams`` vs each seed's ``nn.Sequential`` (the project's layer shapes);
2. the stacked policy and adversary calls vs each seed's own calls on the same inputs;
3. each seed's first collected and prepared batch, and its parameters after one update, vs its
   single run (``tests/test_seeds.py``'s cases, S = 2, 64 frames).

Differences are ``max |group - reference|``, absolute and relative to the reference tensor's
``max |.|`` (the tests' criterion). Prints one JSON line per part.

    python docs/results/seed_batching/2026-12-20-one-stack/tolerances.py
"""

from __future__ import annotations

import json
import sys
import tempfile
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[4]))  # the checkout (for tests/)
warnings.filterwarnings("ignore")

import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torch import nn  # noqa: E402

from tests import test_seeds as ts  # noqa: E402
from torchrl_tg.modules.stacked import SeedParams, StackedHead  # noqa: E402
from torchrl_tg.training.config import compose_config  # noqa: E402
from torchrl_tg.training.seeds import seed_config  # noqa: E402

try:
    from torchrl_tg.training.build import build_group, from_config  # noqa: E402
except ImportError:  # before the training/ rewrite
    from torchrl_tg.training.seeds import build_group  # noqa: E402
    from torchrl_tg.training.trainer import from_config  # noqa: E402


class Worst:
    def __init__(self) -> None:
        #: part -> [max abs, max relative, the entry of the max relative]
        self.d: dict[str, list] = {}

    def add(self, key: str, x: torch.Tensor, ref: torch.Tensor, entry: str = "") -> None:
        x, ref = x.detach().double(), ref.detach().double()
        err = float((x - ref).abs().max()) if ref.numel() else 0.0
        rel = err / ((float(ref.abs().max()) if ref.numel() else 0.0) or 1.0)
        old = self.d.setdefault(key, [0.0, 0.0, ""])
        old[0] = max(old[0], err)
        if rel > old[1]:
            old[1], old[2] = rel, entry

    def add_td(self, prefix: str, a, b) -> None:
        for k in b.keys(True, True):
            x, ref = a.get(k), b.get(k)
            if ref.is_floating_point():
                self.add(f"{prefix}: float entries", x, ref, str(k))
            else:
                key = f"{prefix}: integer/bool elements that differ"
                self.d.setdefault(key, [0, 0, ""])[0] += int((x != ref).sum())


def networks(w: Worst) -> None:
    for out in (3, 1, 6):
        for inp in (11, 17):
            for shape in [(8,), (8, 2), (8, 64)]:
                for rep in range(5):
                    torch.manual_seed(rep)
                    nets = [nn.Sequential(nn.Linear(inp, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(),
                                          nn.Linear(64, out)) for _ in range(shape[0])]
                    head = StackedHead(nets[0], SeedParams(nets))
                    x = torch.randn(*shape, inp) * 3
                    with torch.no_grad():
                        y = head(x)
                        for s, net in enumerate(nets):
                            w.add("StackedHead vs nn.Sequential", y[s], net(x[s].clone()))


def calls(w: Worst) -> None:
    for env, n, S in [("hopper", 1, 8), ("hopper", 2, 8), ("cartpole", 2, 8), ("hopper", 8, 4), ("halfcheetah", 1, 8)]:
        for seed in range(3):
            with tempfile.TemporaryDirectory() as tmp:
                cfg = compose_config([f"env={env}", "algo=tg_ppo", "adversary.collection=adversarial", *ts.TINY,
                                      f"seed={seed}", f"num_seeds={S}", f"collector.num_envs={n}"])
                group, _, _ = build_group(cfg, Path(tmp))
                col, actor, adv = group.collector, group.collector.stacked_actor, group.collector.stacked_adversary
                for norm in actor.normalizer.normalizers:
                    norm.update(torch.randn(64, col.obs_dim) * (1 + torch.rand(col.obs_dim)))
                obs = torch.randn(S, n, col.obs_dim) * 2
                obs = obs[:, 0] if n == 1 else obs
                refs, states = ts._reference_calls(col.members, col.rng, lambda s, m, obs=obs: m._policy_outputs(obs[s].clone()))
                with torch.no_grad():
                    out = actor(obs)
                for s, ref in enumerate(refs):
                    assert torch.equal(col.rng.states[s], states[s])
                    for k, v in ref.items():
                        if k != "observation" and v.is_floating_point():
                            w.add(f"policy call ({env}): {k}", out[k][s], v)
                    if not actor.discrete:
                        w.add(f"policy call ({env}): noise (action - loc)", out["action"][s] - out["loc"][s],
                              ref["action"] - ref["loc"])
                keys = adv._keys
                act = out["action"].reshape(S * n, *out["action"].shape[(2 if n > 1 else 1):])
                inputs = {keys.observation: obs.reshape(S * n, -1), keys.action: act}
                refs, states = ts._reference_calls(col.members, col.rng, lambda s, m, n=n, inputs=inputs: m._noise_source(
                    TensorDict({k: v[s * n:(s + 1) * n] for k, v in inputs.items()}, batch_size=[n])))
                with torch.no_grad():
                    noise = adv(inputs)
                for s, ref in enumerate(refs):
                    assert torch.equal(col.rng.states[s], states[s])
                    w.add("adversary call: noise", noise[s * n:(s + 1) * n], ref)
                group.close()


def first_batch(w: Worst) -> None:
    for case in sorted(ts.CASES):
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            cfg = compose_config([*ts.CASES[case], *ts.TINY, "seed=3", "num_seeds=2"])
            group, collected, prepared, losses, rng_states = ts._group_first_batch(cfg, tmp / "group")
            members = getattr(group, "members", None) or group.trainers
            for s, seed in enumerate((3, 4)):
                single, _ = from_config(seed_config(cfg, seed), tmp / f"single{seed}")
                batch = single.collect()
                assert torch.equal(torch.get_rng_state(), rng_states[s])
                w.add_td("first batch", collected[s], batch)
                w.add_td("first batch, steps 0-4", collected[s][..., :5], batch[..., :5])
                single.prepare(batch)
                w.add_td("prepared batch", prepared[s], batch)
                ref_losses = single.update(batch)
                for p_ref, p in zip(single._all_params, members[s]._all_params):
                    w.add("parameters after one update", p, p_ref, case)
                for k, v in ref_losses.items():
                    if k.startswith("loss_"):
                        w.add("losses", torch.as_tensor(losses[s][k]), torch.as_tensor(v), f"{case} {k}")
                single.close()
            group.close()


def main() -> None:
    torch.set_num_threads(1)
    for name, part in (("networks", networks), ("calls", calls), ("first_batch", first_batch)):
        w = Worst()
        part(w)
        print(json.dumps({"part": name, "max_abs_and_rel": w.d}), flush=True)


if __name__ == "__main__":
    main()
