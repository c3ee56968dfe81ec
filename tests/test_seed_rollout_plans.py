"""A seed group's per-rollout plans (``StackedActor.frozen``, ``StackedAdversary.frozen``) against
the group's usual stacked calls.

Inside a group rollout the stacked actor and the stacked adversary run plans built once per batch
(issue 24: the seed group's share of the cheaper adversarial collection step). The oracle is the
group's usual stacked call (:class:`~torchrl_tg.modules.stacked.StackedNormalizer`,
:class:`~torchrl_tg.modules.stacked.StackedHead`, a ``SigmaPointKernel`` per step), which
``tests/test_seeds.py`` checks against each seed's single run: the plans must give the same bits,
leave every seed's generator (and torch's global one) in the same state, and see weights and
normaliser statistics changed between rollouts.
"""

from __future__ import annotations

import importlib.util
from types import SimpleNamespace

import pytest
import torch
from tensordict.nn import InteractionType

from tests.test_rollout_plans import assert_rollouts_equal
from torchrl_tg.collectors import LeanPolicy
from torchrl_tg.collectors.seeds import (
    SeedRNG,
    StackedActor,
    StackedAdversary,
    _StackedGaussianPlan,
    _StackedSamplingPlan,
)
from torchrl_tg.collectors.vector import _StepInputs
from torchrl_tg.training.config import compose_config

HAS_MUJOCO = importlib.util.find_spec("gymnasium") is not None and importlib.util.find_spec("mujoco") is not None


def _seed_models(S, obs_dim=11, action_dim=3, shared=True):
    """S seeds' project actors and adversaries (``make_actor_critic``, ``make_transition_adversary``),
    each seed's on its own normaliser (shared by its actor and adversary, or one each), with unequal
    statistics and weights away from the initial ones; as the member stand-ins the stacked calls read."""
    from torchrl.data import Bounded, Composite, Unbounded

    from torchrl_tg.modules import ObservationNormalizer, make_transition_adversary
    from torchrl_tg.training.factories import make_actor_critic

    spec = SimpleNamespace(observation_spec=Composite(observation=Unbounded((obs_dim,))),
                           action_spec=Bounded(-1.0, 1.0, (action_dim,)))
    members, params = [], []
    for s in range(S):
        torch.manual_seed(s)
        norm = ObservationNormalizer(obs_dim, clip=5.0)
        norm.update(torch.randn(256, obs_dim) * (2 + s) + s)
        nets = make_actor_critic(spec, normalizer=norm)
        adv_norm = norm if shared else ObservationNormalizer(obs_dim, clip=5.0)
        if not shared:
            adv_norm.update(torch.randn(128, obs_dim) * 3)
        adversary = make_transition_adversary(obs_dim, action_dim, 6, std=0.01, normalizer=adv_norm)
        g = torch.Generator().manual_seed(100 + s)
        with torch.no_grad():
            for p in [*nets.actor.parameters(), *adversary.network.parameters()]:
                p.add_(0.5 * torch.randn(p.shape, generator=g))
        source = adversary.noise_source(normalized_observation_key="observation_normalized" if shared else None)
        members.append(SimpleNamespace(policy=nets.actor, _lean=LeanPolicy.from_actor(nets.actor),
                                       _interaction=InteractionType.RANDOM, _noise_source=source))
        params += [*nets.actor.parameters(), *adversary.network.parameters()]
    return members, params


def _count_plan_calls(monkeypatch):
    """Counts the plans' calls that returned outputs (not the usual call's fallback)."""
    counts = {"actor": 0, "adversary": 0}
    for name, cls in (("actor", _StackedGaussianPlan), ("adversary", _StackedSamplingPlan)):
        call = cls.__call__

        def counted(self, x, call=call, name=name):
            out = call(self, x)
            counts[name] += out is not None
            return out

        monkeypatch.setattr(cls, "__call__", counted)
    return counts


def _group_calls(members, n, steps, plans, normalized_key):
    """``steps`` stacked actor + adversary calls (the collector's per-step order) with or without the
    plans, from fresh seed generators; returns the outputs and every generator state after."""
    S = len(members)
    for m in members:
        m.num_envs = n
    rng = SeedRNG.from_seeds([10 + s for s in range(S)])
    actor = StackedActor.from_actors(members, rng)
    adversary = StackedAdversary.from_members(members, rng)
    assert actor is not None and adversary is not None
    g = torch.Generator().manual_seed(4)
    observations = [torch.randn(S * n, 11, generator=g) * 4 for _ in range(steps)]
    observations[1][0] *= 100  # clipped by the normaliser
    outs = []
    torch.manual_seed(9)
    with torch.no_grad():
        if plans:
            actor_ctx, adv_ctx = actor.frozen(), adversary.frozen(normalized_key=normalized_key)
        else:
            actor_ctx, adv_ctx = actor.cache.frozen(), adversary.cache.frozen()
        with actor_ctx, adv_ctx:
            assert (actor._plan is not None) == plans and (adversary._plan is not None) == plans
            for obs in observations:
                out = actor(obs if n == 1 else obs.reshape(S, n, -1))
                flat = out if n == 1 else {k: v.reshape(S * n, *v.shape[2:]) for k, v in out.items()}
                noise = adversary(_StepInputs(obs.numpy(), obs.numpy(), flat, False))
                outs.append((out, noise))
    assert actor._plan is None and adversary._plan is None  # left with the contexts
    return outs, rng.states, torch.get_rng_state()


def _assert_same(ref, new):
    (ref_outs, ref_states, ref_rng), (new_outs, new_states, new_rng) = ref, new
    assert torch.equal(ref_rng, new_rng)
    assert len(ref_states) == len(new_states) and all(torch.equal(a, b) for a, b in zip(ref_states, new_states))
    for (a, xa), (b, xb) in zip(ref_outs, new_outs):
        assert list(a) == list(b)  # same keys, same order
        for k in a:
            assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and torch.equal(a[k], b[k]), k
        assert xa.dtype == xb.dtype and xa.shape == xb.shape and torch.equal(xa, xb)


@pytest.mark.parametrize("S", [2, 3, 4])
@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("shared", [True, False])
def test_stacked_plans_are_bitwise_the_stacked_calls(monkeypatch, S, n, shared):
    members, _ = _seed_models(S, shared=shared)
    key = "observation_normalized" if shared else None
    ref = _group_calls(members, n, 12, plans=False, normalized_key=None)
    counts = _count_plan_calls(monkeypatch)
    new = _group_calls(members, n, 12, plans=True, normalized_key=key)
    assert counts == {"actor": 12, "adversary": 12}  # every step ran the plans
    _assert_same(ref, new)
    noise = torch.cat([x for _, x in new[0]])
    assert noise.abs().sum() > 0 and noise.unique().numel() > 10


def test_stacked_plans_see_weights_and_statistics_changed_between_rollouts():
    members, params = _seed_models(3)
    first = (_group_calls(members, 2, 4, plans=False, normalized_key=None),
             _group_calls(members, 2, 4, plans=True, normalized_key="observation_normalized"))
    with torch.no_grad():
        for p in params:
            p.mul_(0.8)  # an optimiser step between rollouts
        for m in members:
            m._lean._modules[0].update(torch.randn(64, 11) * 7)  # the shared normaliser's statistics
    second = (_group_calls(members, 2, 4, plans=False, normalized_key=None),
              _group_calls(members, 2, 4, plans=True, normalized_key="observation_normalized"))
    _assert_same(*first)
    _assert_same(*second)
    assert not torch.equal(first[1][0][0][0]["loc"], second[1][0][0][0]["loc"])


def test_stacked_plans_build_only_where_they_reproduce_the_calls():
    from tensordict.nn import TensorDictModule
    from torchrl.modules import ProbabilisticActor

    members, _ = _seed_models(2)
    for m in members:
        m.num_envs = 1
    rng = SeedRNG.from_seeds([0, 1])
    actor = StackedActor.from_actors(members, rng)
    assert _StackedGaussianPlan.build(actor) is not None
    adversary = StackedAdversary.from_members(members, rng)
    assert _StackedSamplingPlan.build(adversary) is not None
    # a forward hook on a layer: the usual call runs it, so no plan
    hook = actor.networks[0][1].register_forward_hook(lambda *a: None)
    assert _StackedGaussianPlan.build(actor) is None
    hook.remove()
    # a Categorical actor: the usual stacked call
    from tensordict.nn import TensorDictSequential

    from torchrl_tg.modules import ObservationNormalizer

    cats = []
    for _ in range(2):
        net = TensorDictModule(torch.nn.Linear(4, 2), ["observation_normalized"], ["logits"])
        policy = TensorDictSequential(ObservationNormalizer(4), ProbabilisticActor(
            net, in_keys=["logits"], return_log_prob=True, distribution_class=torch.distributions.Categorical))
        cats.append(SimpleNamespace(policy=policy, _lean=LeanPolicy.from_actor(policy),
                                    _interaction=InteractionType.RANDOM, num_envs=1))
    cat_actor = StackedActor.from_actors(cats, SeedRNG.from_seeds([0, 1]))
    assert cat_actor is not None and cat_actor.discrete and _StackedGaussianPlan.build(cat_actor) is None
    # a step the adversary plan does not cover (float64 inputs) goes the usual way, with no draw taken
    plan = _StackedSamplingPlan.build(adversary)
    before = [st.clone() for st in rng.states]
    assert plan({"observation": torch.randn(2, 11, dtype=torch.float64), "action": torch.randn(2, 3)}) is None
    assert all(torch.equal(a, b) for a, b in zip(before, rng.states))


def test_collector_shares_the_normalized_observation_only_for_one_normaliser():
    """``SeedGroupCollector._shared_normalized_key``: the actor's normalised observation stands in for
    the adversary's own only where each seed's two normalisers are one object."""
    from torchrl_tg.collectors.seeds import SeedGroupCollector

    for shared in (True, False):
        members, _ = _seed_models(2, shared=shared)
        for m in members:
            m.num_envs = 1
        rng = SeedRNG.from_seeds([0, 1])
        fake = SimpleNamespace(stacked_actor=StackedActor.from_actors(members, rng),
                               stacked_adversary=StackedAdversary.from_members(members, rng), members=members)
        key = SeedGroupCollector._shared_normalized_key(fake)
        assert key == ("observation_normalized" if shared else None)


needs_mujoco = pytest.mark.skipif(not HAS_MUJOCO, reason="needs gymnasium and mujoco")


@needs_mujoco
@pytest.mark.parametrize("algo,S,num_envs", [("ppo", 2, 1), ("tg_ppo", 2, 1), ("tg_ppo", 3, 2), ("ppo", 4, 2),
                                             ("tg_ppo", 4, 1)])
def test_group_rollouts_with_plans_equal_rollouts_without(monkeypatch, tmp_path, algo, S, num_envs):
    """Whole SeedGroupCollector batches (Hopper; TG-PPO's default adversarial collection): with the
    plans = without them, bitwise (every entry, every seed's generator, torch's global generator),
    over two batches with the weights and normaliser statistics changed between them."""
    from torchrl_tg.training.build import build_group

    def collect(plans: bool):
        cfg = compose_config(["env=hopper", f"algo={algo}", f"collector.num_envs={num_envs}",
                              "collector.frames_per_batch=64", "collector.backend=vector", "seed=3",
                              f"num_seeds={S}", "logger=none", "logger.progress_bar=false"])
        group, _, _ = build_group(cfg, tmp_path / f"{plans}")
        col = group.collector
        assert col.stacked_actor is not None
        assert (col.stacked_adversary is not None) == (algo == "tg_ppo")
        if algo == "tg_ppo":
            assert col._shared_normalized_key() == "observation_normalized"
        actor = col.stacked_actor
        params = [p for net in actor.networks for p in net.parameters()] + list(actor._scale_params)
        if col.stacked_adversary is not None:
            params += [p for a in col.stacked_adversary.adversaries for p in a.network.parameters()]
        g = torch.Generator().manual_seed(3)
        with torch.no_grad():
            for p in params:
                p.add_(0.3 * torch.randn(p.shape, generator=g))
            for norm in actor.normalizer.normalizers:
                norm.update(torch.randn(256, 11, generator=g) * 3 + 1)
        with monkeypatch.context() as m:
            if not plans:
                m.setattr(_StackedGaussianPlan, "build", classmethod(lambda cls, a: None))
                m.setattr(_StackedSamplingPlan, "build", classmethod(lambda cls, a, k=None: None))
            torch.manual_seed(2)
            first = col.rollout()
            assert col.stacked_actor._plan is None
            with torch.no_grad():
                for p in params:
                    p.mul_(0.9)  # an update between batches
                for norm in actor.normalizer.normalizers:
                    norm.update(torch.randn(64, 11, generator=g))
            second = col.rollout()
        states = col.rng.states
        col.shutdown()
        return [first, second], states, torch.get_rng_state()

    ref, ref_states, ref_rng = collect(plans=False)
    counts = _count_plan_calls(monkeypatch)
    new, new_states, new_rng = collect(plans=True)
    steps = 2 * 64 // num_envs  # two batches of 64 frames per seed
    assert counts == {"actor": steps, "adversary": steps if algo == "tg_ppo" else 0}
    assert torch.equal(ref_rng, new_rng)
    assert all(torch.equal(a, b) for a, b in zip(ref_states, new_states, strict=True))
    assert_rollouts_equal(ref, new, adversarial=algo == "tg_ppo")
