"""The seed dimension: stacked networks and the fused objective run once on ``[S, ...]`` rows.

- :class:`StackedHead` equals each seed's own module (values and gradients), batched for the
  project's heads and through vmap for any other module; on :class:`SeedParams` (collection's use)
  it equals each seed's own ``nn.Sequential`` (the per-seed reference) for 1-D and 2-D per-seed
  inputs, and sees the seeds' weight changes;
- :class:`StackedNormalizer` equals each seed's ``normalize``;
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
from torchrl_tg.modules import ObservationNormalizer, StackedHead
from torchrl_tg.modules.stacked import SeedParams, StackedNormalizer
from torchrl_tg.training.build import build_group
from torchrl_tg.training.config import compose_config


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
    for s, (t, p) in enumerate(zip(group.members, parts)):
        t._data_iter = iter([p])
        with group.updater.rng.use(s):
            b = t.collect()
            t.prepare(b)
        datas.append(t.updater.gather(b.reshape(-1)))
    stacked = group.updater.stacked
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


@pytest.mark.parametrize("shape", [(8, 11), (8, 2, 11), (8, 64, 17)],
                         ids=["one env per seed", "two envs per seed", "64 rows per seed"])
@pytest.mark.parametrize("out", [3, 1])
def test_stacked_head_on_seed_params_equals_each_seeds_network(shape, out):
    """Collection's stacked MLP (:class:`StackedHead` on the stacks of the seeds' own modules)
    against each seed's own ``nn.Sequential`` on its rows (the per-seed reference), with the
    project's layer shapes: the 64 -> 3 action head and 64 -> 1 value head are where one batched
    product over the seeds rounds differently from ``F.linear``.

    Measured (5 draws each of these shapes, 64 -> 1/3/6 output layers, inputs ``3 * randn``):
    at most 2.4e-7 absolute on outputs of order 1 (4 ulp). Tolerance: atol 2e-6, rtol 1e-5. An
    in-place weight change is seen by the next call (the stacks are rebuilt)."""
    torch.manual_seed(0)
    S, i = shape[0], shape[-1]
    nets = [nn.Sequential(nn.Linear(i, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, out))
            for _ in range(S)]
    head = StackedHead(nets[0], SeedParams(nets))
    assert head.batched
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        x = torch.randn(shape, generator=g) * 3
        y = head(x)
        assert y.shape == (*shape[:-1], out)
        for s, net in enumerate(nets):
            torch.testing.assert_close(y[s], net(x[s].clone()), atol=2e-6, rtol=1e-5)
        nets[1][0].weight.add_(0.5)
        y2 = head(x)
        torch.testing.assert_close(y2[1], nets[1](x[1].clone()), atol=2e-6, rtol=1e-5)
        assert not torch.allclose(y2[1], y[1])
        assert torch.equal(y2[0], y[0])


def test_stacked_normalizer_equals_each_seeds_normalize():
    norms = [ObservationNormalizer(4, clip=3.0) for _ in range(3)]
    for s, n in enumerate(norms):
        n.update(torch.randn(100, 4) * (s + 1) + s)
    stacked = StackedNormalizer(norms)
    x = torch.randn(3, 5, 4) * 4
    y = stacked(x)
    for s, n in enumerate(norms):
        assert torch.equal(y[s], n.normalize(x[s])), s  # elementwise: the same ops per element
    norms[2].update(torch.randn(10, 4) + 7)  # a statistics update is seen
    assert torch.equal(stacked(x)[2], norms[2].normalize(x[2]))
    with pytest.raises(ValueError, match="clip"):
        StackedNormalizer([ObservationNormalizer(4, clip=3.0), ObservationNormalizer(4)])


def test_stack_layer_plans_runs_each_network_and_refuses_other_architectures():
    """``stack_layer_plans``: a subset of the stacked networks run as one (each row of the output
    that network's own forward, to float32 rounding), and ``None`` for plans that are not one
    architecture with the same stateless activations."""
    from torchrl_tg.modules.stacked import (
        layer_plan,
        run_layers,
        run_stacked_layers,
        stack_layer_plans,
    )

    torch.manual_seed(0)
    nets = [nn.Sequential(nn.Linear(5, 16), nn.Tanh(), nn.Linear(16, 16), nn.Tanh(), nn.Linear(16, 3))
            for _ in range(4)]
    plans = [layer_plan(list(n)) for n in nets]
    stacked = stack_layer_plans(plans)
    pick = [3, 1, 1]
    sub = [(f, None, None) if f else (None, b[pick], w[pick].transpose(1, 2)) for f, b, w in stacked]
    x = torch.randn(3, 7, 5)
    out = run_stacked_layers(sub, x)
    for row, k in enumerate(pick):
        torch.testing.assert_close(out[row], run_layers(plans[k], x[row]), rtol=1e-6, atol=1e-6)

    def plan(*mods):
        return layer_plan(list(mods))

    base = plan(nn.Linear(5, 16), nn.Tanh(), nn.Linear(16, 3))
    for other in (plan(nn.Linear(5, 16), nn.ReLU(), nn.Linear(16, 3)),        # another activation
                  plan(nn.Linear(5, 8), nn.Tanh(), nn.Linear(8, 3)),          # another width
                  plan(nn.Linear(5, 16), nn.Tanh()),                          # fewer layers
                  plan(nn.Linear(5, 16, bias=False), nn.Tanh(), nn.Linear(16, 3))):  # no bias
        assert stack_layer_plans([base, other]) is None
    leaky = [plan(nn.Linear(5, 16), nn.LeakyReLU(s), nn.Linear(16, 3)) for s in (0.1, 0.2)]
    assert stack_layer_plans(leaky) is None  # the activations' settings differ
    assert stack_layer_plans([leaky[0], plan(nn.Linear(5, 16), nn.LeakyReLU(0.1), nn.Linear(16, 3))]) is not None
    prelu = [plan(nn.Linear(5, 16), nn.PReLU(), nn.Linear(16, 3)) for _ in range(2)]
    assert stack_layer_plans(prelu) is None  # an activation with parameters
