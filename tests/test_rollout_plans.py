"""Per-rollout plans (``LeanPolicy.frozen``, ``AdversaryNoiseSource.frozen``) against the usual path.

Inside a rollout the collector runs the project's Gaussian actor and the adversary's sampler as
plans built once per batch (issue 24: the per-step overhead of adversarial collection). The oracle
is the usual path (modules called, distributions built per step), which ``tests/test_vector_collector.py``
checks against TorchRL's ``Collector``: the plans must give the same bits and leave torch's
generators in the same state, and must see weights changed between rollouts.
"""

from __future__ import annotations

import importlib.util

import pytest
import torch
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_tg.collectors import LeanPolicy
from torchrl_tg.collectors.policy import _GaussianPlan
from torchrl_tg.modules import make_transition_adversary
from torchrl_tg.modules.adversary import AdversaryNoiseSource, _SamplingPlan
from torchrl_tg.training.config import compose_config

HAS_MUJOCO = importlib.util.find_spec("gymnasium") is not None and importlib.util.find_spec("mujoco") is not None


def _gaussian_models(obs_dim=11, action_dim=3, seed=0):
    """The project's actor (normaliser, MLP, state-independent scale, IndependentNormal) and adversary
    on a shared normaliser, with non-trivial statistics and weights (no env needed)."""
    from torchrl_tg.modules import ObservationNormalizer
    from torchrl_tg.training.factories import make_actor_critic

    class _Spec:  # the two specs make_actor_critic reads
        def __init__(self):
            from torchrl.data import Bounded, Composite, Unbounded

            self.observation_spec = Composite(observation=Unbounded((obs_dim,)))
            self.action_spec = Bounded(-1.0, 1.0, (action_dim,))

    torch.manual_seed(seed)
    normalizer = ObservationNormalizer(obs_dim, clip=10.0)
    normalizer.update(torch.randn(256, obs_dim) * 3 + 1)
    nets = make_actor_critic(_Spec(), normalizer=normalizer)
    adversary = make_transition_adversary(obs_dim, action_dim, 6, std=0.01, normalizer=normalizer)
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():  # away from the initial (nominal, zero-head) weights
        for p in [*nets.actor.parameters(), *adversary.network.parameters()]:
            p.add_(0.5 * torch.randn(p.shape, generator=g))
    return nets.actor, adversary


def _policy_calls(lean, observations, frozen):
    torch.manual_seed(7)
    outs = []
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        if frozen:
            with lean.frozen():
                assert lean._plan is not None
                outs = [dict(lean({"observation": o})) for o in observations]
        else:
            outs = [dict(lean({"observation": o})) for o in observations]
    return outs, torch.get_rng_state()


@pytest.mark.parametrize("batch", [(), (8,), (2, 4)])
def test_policy_plan_is_bitwise_the_lean_path(batch):
    actor, _ = _gaussian_models()
    lean = LeanPolicy.from_actor(actor)
    obs = [torch.randn(*batch, 11) * 4 for _ in range(5)]
    obs[2] = obs[2] * 100  # clipped by the normaliser
    ref, ref_rng = _policy_calls(lean, obs, frozen=False)
    new, new_rng = _policy_calls(lean, obs, frozen=True)
    assert lean._plan is None  # left with the context
    assert torch.equal(ref_rng, new_rng)
    for a, b in zip(ref, new):
        assert list(a) == list(b)  # same keys, same order
        for k in a:
            assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
            assert torch.equal(a[k], b[k]), k


def test_policy_plan_sees_weights_changed_between_rollouts_and_falls_back():
    actor, _ = _gaussian_models()
    lean = LeanPolicy.from_actor(actor)
    obs = [torch.randn(11) for _ in range(3)]
    with torch.no_grad():
        for p in actor.parameters():
            p.mul_(1.5)  # an optimiser step between rollouts
        scale = next(m for m in actor.modules() if hasattr(m, "state_independent_scale"))
        scale.state_independent_scale = torch.nn.Parameter(scale.state_independent_scale + 0.3)  # replaced
    ref, _ = _policy_calls(lean, obs, frozen=False)
    new, _ = _policy_calls(lean, obs, frozen=True)
    for a, b in zip(ref, new):
        assert all(torch.equal(a[k], b[k]) for k in a)
    # deterministic calls inside the context take the usual path
    with torch.no_grad(), lean.frozen(), set_exploration_type(ExplorationType.DETERMINISTIC):
        out = lean({"observation": obs[0]})
    assert torch.equal(out["action"], out["loc"])
    # a discrete actor (Categorical) has no plan
    from tensordict.nn import TensorDictModule
    from torchrl.modules import ProbabilisticActor

    net = TensorDictModule(torch.nn.Linear(4, 2), ["observation"], ["logits"])
    cat = ProbabilisticActor(net, in_keys=["logits"], return_log_prob=True,
                             distribution_class=torch.distributions.Categorical)
    assert _GaussianPlan.build(LeanPolicy.from_actor(cat)) is None


def test_policy_plan_follows_torch_argument_validation_on_nan():
    """TorchRL turns torch's distribution argument checks off on import: a NaN observation then
    gives NaN outputs on both paths; with the checks on, both raise ValueError."""
    actor, _ = _gaussian_models()
    lean = LeanPolicy.from_actor(actor)
    bad = [torch.full((11,), float("nan"))]
    ref, _ = _policy_calls(lean, bad, frozen=False)
    new, _ = _policy_calls(lean, bad, frozen=True)
    assert ref[0]["action_log_prob"].isnan() and new[0]["action_log_prob"].isnan()
    before = torch.distributions.Distribution._validate_args
    torch.distributions.Distribution.set_default_validate_args(True)
    try:
        with pytest.raises(ValueError):
            _policy_calls(lean, bad, frozen=False)
        with pytest.raises(ValueError, match="NaN"):
            _policy_calls(lean, bad, frozen=True)
    finally:
        torch.distributions.Distribution.set_default_validate_args(before)


def _adversary_draws(source, inputs, frozen):
    torch.manual_seed(5)
    gen_state = source.generator.get_state() if source.generator is not None else None
    with torch.no_grad():
        if frozen:
            with source.frozen():
                assert source._plan is not None
                out = [source(x) for x in inputs]
        else:
            out = [source(x) for x in inputs]
    rng = source.generator.get_state() if gen_state is not None else torch.get_rng_state()
    if gen_state is not None:
        source.generator.set_state(gen_state)
    return out, rng


@pytest.mark.parametrize("n", [1, 8])
@pytest.mark.parametrize("generator", [None, 11])
def test_adversary_plan_is_bitwise_the_sampling_path(n, generator):
    actor, adversary = _gaussian_models()
    gen = None if generator is None else torch.Generator().manual_seed(generator)
    source = adversary.noise_source(gen, normalized_observation_key="observation_normalized")
    inputs = []
    for _ in range(20):
        obs = torch.randn(n, 11) * 3
        inputs.append({"observation": obs, "observation_normalized": adversary.normalizer.normalize(obs),
                       "action": torch.randn(n, 3)})
    ref, ref_rng = _adversary_draws(source, inputs, frozen=False)
    new, new_rng = _adversary_draws(source, inputs, frozen=True)
    assert source._plan is None
    assert torch.equal(ref_rng, new_rng)
    for a, b in zip(ref, new):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
    cells = torch.cat([adversary.dist_from_logits(torch.zeros(1, 6, 9)).cells(x) for x in new])
    assert cells.unique().numel() > 3  # non-nominal weights: draws spread over the cells


def test_adversary_plan_builds_only_where_it_reproduces_the_path():
    _, adversary = _gaussian_models()
    assert _SamplingPlan.build(adversary.noise_source(normalized_observation_key="observation_normalized"))
    assert _SamplingPlan.build(adversary.noise_source()) is None  # normalises itself: the usual path
    thesis = make_transition_adversary(11, 3, 6, std=0.01, ratio_mode="thesis", normalizer=adversary.normalizer)
    assert _SamplingPlan.build(thesis.noise_source(normalized_observation_key="observation_normalized")) is None
    # a step the plan does not cover (integer index actions) goes the usual way, same result
    disc = make_transition_adversary(4, 2, 2, std=0.05, normalizer=adversary.normalizer.__class__(4))
    src = AdversaryNoiseSource(disc, normalized_observation_key="observation_normalized")
    td = {"observation": torch.randn(3, 4), "observation_normalized": torch.randn(3, 4),
          "action": torch.randint(2, (3,))}
    ref, _ = _adversary_draws(src, [td], frozen=False)
    new, _ = _adversary_draws(src, [td], frozen=True)
    assert torch.equal(ref[0], new[0])


needs_mujoco = pytest.mark.skipif(not HAS_MUJOCO, reason="needs gymnasium and mujoco")


@needs_mujoco
@pytest.mark.parametrize("algo,num_envs", [("ppo", 1), ("tg_ppo", 1), ("tg_ppo", 4)])
def test_rollouts_with_plans_equal_rollouts_without(monkeypatch, algo, num_envs):
    """Whole VectorCollector batches (Hopper, adversarial collection for TG-PPO): with the plans =
    without them, bitwise, over two batches with a weight update between them."""
    from torchrl_tg.training.build import _adversary_noise_source
    from torchrl_tg.training.factories import make_collector, make_env, make_models

    def collect(plans: bool):
        cfg = compose_config(["env=hopper", f"algo={algo}", f"collector.num_envs={num_envs}",
                              "collector.frames_per_batch=96", "collector.backend=vector"])
        torch.manual_seed(0)
        proof = make_env(cfg.env, seed=0)
        models = make_models(cfg.algo, cfg.adversary, cfg.env, proof)
        proof.close()
        models.normalizer.update(torch.randn(256, 11) * 3 + 1)
        g = torch.Generator().manual_seed(3)
        params = [*models.actor.parameters()] + ([*models.adversary.parameters()] if models.adversary else [])
        with torch.no_grad():
            for p in params:
                p.add_(0.3 * torch.randn(p.shape, generator=g))
        source = _adversary_noise_source(models) if models.adversary is not None else None
        col = make_collector(cfg.collector, cfg.env, models.actor, seed=1, total_frames=-1, noise_source=source)
        with monkeypatch.context() as m:
            if not plans:
                m.setattr(_GaussianPlan, "build", classmethod(lambda cls, lean: None))
                m.setattr(_SamplingPlan, "build", classmethod(lambda cls, src: None))
            torch.manual_seed(2)
            first = col.rollout()
            with torch.no_grad():
                for p in params:
                    p.mul_(0.9)  # an update between batches
                models.normalizer.update(torch.randn(64, 11))
            second = col.rollout()
        col.shutdown()
        return [first, second], torch.get_rng_state()

    ref, ref_rng = collect(plans=False)
    new, new_rng = collect(plans=True)
    assert torch.equal(ref_rng, new_rng)
    assert_rollouts_equal(ref, new, adversarial=algo == "tg_ppo")


def assert_rollouts_equal(ref, new, *, adversarial: bool) -> None:
    """Rollouts with and without plans: the same keys, batch sizes, dtypes and values, bit for bit;
    under adversarial collection the noise is not all zeros (the adversary's draw was exercised)."""
    for a, b in zip(ref, new):
        ka = set(a.keys(True, True))
        assert ka == set(b.keys(True, True)) and a.batch_size == b.batch_size
        for k in ka:
            assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k
    if adversarial:
        assert new[0]["next", "transition_noise"].abs().sum() > 0


def test_step_inputs_mapping():
    import numpy as np

    from torchrl_tg.collectors.vector import _StepInputs

    obs, nom = np.ones((1, 3), np.float32), np.zeros((1, 3), np.float32)
    out = {"observation": torch.ones(3), "action": torch.arange(2.0), "action_log_prob": torch.tensor(0.5)}
    m = _StepInputs(obs, nom, out, True)
    assert list(m) == ["observation", "nominal_observation", "action", "action_log_prob"] and len(m) == 4
    assert m["action"].shape == (1, 2) and m["action_log_prob"].shape == (1,)
    assert torch.equal(m["observation"], torch.ones(1, 3)) and m.get("missing") is None
    batched = _StepInputs(obs, nom, {"action": torch.ones(1, 2)}, False)
    assert batched["action"].shape == (1, 2)
    assert dict(batched).keys() == {"observation", "nominal_observation", "action"}
