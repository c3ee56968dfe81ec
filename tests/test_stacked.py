"""The seed-dimension update: stacked heads and the fused objective run once on ``[S, B, ...]`` rows.

- :class:`StackedHead` equals each seed's own module (values and gradients), batched for the
  project's heads and through vmap for any other module;
- ``FusedPPOObjective(..., heads=SeedHeads(...))`` on S seeds' rows gives each seed's own
  objective outputs (PPO, TG-PPO with its adversary and per-seed beta, Categorical and Gaussian
  actors), to float32 rounding.
"""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import AddStateIndependentNormalScale
from torch import nn

from tests.test_seeds import TINY
from torchrl_tg.modules import StackedHead
from torchrl_tg.training.config import compose_config
from torchrl_tg.training.seeds import build_group


def _stack(modules):
    names = [n for n, _ in modules[0].named_parameters()]
    return {n: torch.stack([dict(m.named_parameters())[n].detach() for m in modules]).requires_grad_()
            for n in names}


def _policy(i, o):
    return nn.Sequential(nn.Linear(i, 16), nn.Tanh(), nn.Linear(16, o), AddStateIndependentNormalScale(o))


@pytest.mark.parametrize("kind", ["mlp", "gaussian", "other"])
def test_stacked_head_equals_each_seed_module(kind):
    torch.manual_seed(0)
    S, B, i, o = 3, 5, 4, 2
    make = {"mlp": lambda: nn.Sequential(nn.Linear(i, 16), nn.ReLU(), nn.Linear(16, o)),
            "gaussian": lambda: _policy(i, o),
            "other": lambda: nn.Sequential(nn.Linear(i, 16), nn.LayerNorm(16), nn.Linear(16, o))}[kind]
    mods = [make() for _ in range(S)]
    for m in mods:  # distinct scales per seed
        for p in m.parameters():
            p.data.add_(torch.randn_like(p) * 0.1)
    params = _stack(mods)
    head = StackedHead(mods[0], params)
    assert head.batched == (kind != "other")
    x = torch.randn(S, B, i)
    y = head(x)
    ys = y if isinstance(y, tuple) else (y,)
    total = sum(t.square().sum() for t in ys)
    total.backward()
    for s in range(S):
        ref = mods[s](x[s])
        refs = ref if isinstance(ref, tuple) else (ref,)
        for a, b in zip(ys, refs):
            torch.testing.assert_close(a[s], b, rtol=1e-6, atol=1e-6)
        sum(t.square().sum() for t in refs).backward()
        for n, p in mods[s].named_parameters():
            torch.testing.assert_close(params[n].grad[s], p.grad, rtol=1e-5, atol=1e-6)


def test_stacked_head_names_a_missing_parameter():
    m = nn.Linear(3, 2)
    with pytest.raises(ValueError, match="no stacked parameter 'head.bias'"):
        StackedHead(m, {"head.weight": torch.zeros(2, 2, 3)}, "head.")


CASES = {
    "ppo-hopper": ["env=hopper", "algo=ppo"],
    "tg_ppo-hopper-adversarial": ["env=hopper", "algo=tg_ppo", "adversary.collection=adversarial"],
    "tg_pg-cartpole": ["env=cartpole", "algo=tg_pg", "adversary.collection=nominal"],
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_seed_dimension_objective_equals_each_seeds_objective(tmp_path, case):
    cfg = compose_config([*CASES[case], *TINY, "seed=0", "num_seeds=3"])
    group, _, _ = build_group(cfg, tmp_path)
    parts = group.collector.split(group.collector.rollout())
    datas = []
    for s, (t, p) in enumerate(zip(group.trainers, parts)):
        t._data_iter = iter([p])
        with group.rng.use(s):
            b = t.collect()
            t.prepare(b)
        datas.append(t.updater.gather(b.reshape(-1)))
    stacked = group.stacked
    objectives = stacked.objectives
    # move every seed's parameters apart (then into its own modules), so that the KL, the ratios
    # and each seed's beta matter: a seed reading another's parameters or beta would show
    with torch.no_grad():
        for p in stacked.params.values():
            p.add_(torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())) * 0.3)
    stacked.write_back()
    if stacked.has_adversary:
        for s, o in enumerate(objectives):
            o.loss.beta.fill_(0.5 * (s + 1))
    data = {k: torch.stack([d[k] for d in datas]) for k in datas[0]}
    n = next(iter(datas[0].values())).shape[0]
    g = torch.Generator().manual_seed(1)
    idx = torch.stack([torch.randperm(n, generator=g)[:16] for _ in objectives])
    modes = ["agent", "joint", "adversary"] if stacked.has_adversary else ["agent"]
    for mode in modes:
        out = stacked.losses(data, idx, mode)
        for s, o in enumerate(objectives):
            rows = o.minibatch(datas[s], idx[s])
            ref = o.adversary_loss(rows, None) if mode == "adversary" else o(rows, None, with_adversary=mode == "joint")
            assert set(out) == set(ref), mode
            for k, v in ref.items():
                assert out[k].shape == (len(objectives),), (mode, k)
                torch.testing.assert_close(out[k][s], torch.as_tensor(v, dtype=out[k].dtype).reshape(()),
                                           rtol=1e-5, atol=1e-6, msg=f"{case} {mode} seed {s}: {k}")
    if stacked.has_adversary:  # the template's own beta is left as it was
        assert float(objectives[0].loss.beta) == pytest.approx(0.5)
    group.close()


@pytest.mark.parametrize("shape", [(3, 11), (3, 2, 11)], ids=["one env per seed", "two envs per seed"])
def test_collection_network_gives_each_seeds_bits_and_fresh_outputs(shape):
    """The collection's stacked MLP (``_StackedNetwork``: batched, row-wise or reference layers,
    chosen by its probe) gives each seed's own ``nn.Sequential`` bits, for 1-D and 2-D per-seed
    inputs; its outputs are not views of the reusable row buffers (a later call leaves them as they were)."""
    from torchrl_tg.collectors.seeds import SeedRNG, _StackedNetwork

    torch.manual_seed(0)
    nets = [nn.Sequential(nn.Linear(11, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, 3))
            for _ in range(shape[0])]
    stacked = _StackedNetwork([list(n) for n in nets], [], SeedRNG.from_seeds(range(shape[0])))
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        x = torch.randn(shape, generator=g)
        y = stacked._mlp(x)
        kept = y.clone()
        for s, net in enumerate(nets):
            assert torch.equal(y[s], net(x[s].clone())), s
        stacked._mlp(torch.randn(shape, generator=g))
    assert torch.equal(y, kept)
    assert set(stacked.linear_paths.values()) <= set(stacked._LINEAR_PATHS)
