"""Sharper tests of ``modules/adversary.py``, written for the mutation check (docs/results/mutation/)."""

from __future__ import annotations

import itertools
import math
import re

import numpy as np
import pytest
import torch

from torchrl_tg.modules import SigmaPointKernel, make_transition_adversary
from torchrl_tg.modules.sigma_points import _cell_tables, log_nominal_cell_probs


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_velocity_dim_is_checked_by_name(bad):
    with pytest.raises(ValueError, match=r"^velocity_dim must be an integer >= 1, got "):
        make_transition_adversary(3, 1, velocity_dim=bad, std=0.1)


@pytest.mark.parametrize("ratio_mode, count", [("exact", 2), ("thesis", 1)])
def test_uniforms_are_drawn_on_the_logits_device(ratio_mode, count):
    """``draw_uniforms`` allocates float64 uniforms on the logits' device (``meta`` stands in for an
    accelerator, as in tests/test_mutation_kills_sigma_points.py): the cells' and, in exact mode, the
    in-cell ones."""
    nominal = log_nominal_cell_probs(9, 0.1, dtype=torch.float32)
    kernel = SigmaPointKernel(torch.zeros(4, 2, 9, device="meta"), nominal.to("meta"), std=0.1,
                              ratio_mode=ratio_mode)
    uniforms = kernel.draw_uniforms((3, 4, 2))
    assert len(uniforms) == count == kernel.num_uniforms
    for u in uniforms:
        assert (u.device.type, u.dtype, tuple(u.shape)) == ("meta", torch.float64, (3, 4, 2))



@pytest.mark.parametrize("sample_shape", [(), (3,)])
def test_thesis_samples_are_the_sigma_points_the_uniforms_pick(sample_shape):
    """Thesis mode: the cell is the first whose cumulative weight reaches ``u * total`` (a loop over
    the cells), the noise its sigma point ``(cell - h) * std * sqrt(2 ln 2)`` exactly, for a sample
    shape equal to the batch shape (the exact mode's CPU path's condition) and another."""
    g = torch.Generator().manual_seed(9)
    std, k = 0.1, 9
    logits = torch.randn(4, 2, k, generator=g)
    kernel = SigmaPointKernel(logits, log_nominal_cell_probs(k, std, dtype=torch.float32), std=std,
                              ratio_mode="thesis")
    shape = torch.Size(sample_shape) + kernel.batch_shape
    (u,) = kernel.draw_uniforms(shape, g)
    out = kernel.sample_from_uniforms((u,), shape)
    assert out.shape == shape and out.dtype == torch.float32
    w = torch.softmax(logits.double(), -1)
    spacing = std * math.sqrt(2 * math.log(2))
    for idx in itertools.product(*map(range, shape)):
        cdf = w[idx[-2:]].cumsum(-1)
        target = float(u[idx]) * float(cdf[-1])
        cell = min(sum(float(c) < target for c in cdf), k - 1)
        assert float(out[idx]) == pytest.approx((cell - k // 2) * spacing, rel=1e-6, abs=1e-9), idx


def test_far_tail_cells_are_sampled_on_the_torch_path():
    """K = 101 cells at std 0.1: the outer cells' nominal mass underflows (``any_underflow``), which
    only the torch path handles (``x = b - Exp(|b|)`` there); the CPU shortcut is not taken, so the
    samples are the torch path's, bit for bit, and finite."""
    k, std = 101, 0.1
    assert _cell_tables(k, std, "cpu").any_underflow
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(6, 2, k, generator=g) * 3
    kernel = SigmaPointKernel(logits, log_nominal_cell_probs(k, std, dtype=torch.float32), std=std)
    uniforms = kernel.draw_uniforms(kernel.batch_shape, g)
    out = kernel.sample_from_uniforms(uniforms)
    ref = kernel._sample_from_uniforms_torch(kernel.log_weights.exp().cumsum(-1), uniforms, kernel.batch_shape)
    assert torch.equal(out, ref) and torch.isfinite(out).all()


@pytest.mark.parametrize("ratio_mode", ["exact", "thesis"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_samples_are_in_the_logits_dtype_on_the_torch_path(ratio_mode, dtype):
    """The torch path (a sample shape other than the batch shape) returns the logits' dtype, and the
    same values as the batch-shaped draws of each sample row (the CPU path where it is taken)."""
    g = torch.Generator().manual_seed(10)
    kernel = SigmaPointKernel(torch.randn(4, 2, 9, generator=g, dtype=dtype),
                              log_nominal_cell_probs(9, 0.1, dtype=dtype), std=0.1, ratio_mode=ratio_mode)
    uniforms = kernel.draw_uniforms((3, 4, 2), g)
    out = kernel.sample_from_uniforms(uniforms, (3, 4, 2))
    assert out.dtype == dtype and out.shape == (3, 4, 2)
    for i in range(3):
        row = kernel.sample_from_uniforms([u[i] for u in uniforms])
        assert row.dtype == dtype and torch.equal(out[i], row)


def test_action_features_in_the_observation_dtype_and_one_hot_shapes():
    """A float64 action is cast to the float32 observation's dtype; a one-hot integer action with a
    time dimension ``[B, T, n]`` (T != n, n = 4 and 2) is read as one-hot, and an index ``[B, T, 1]`` as its one-hot; with one discrete action (n = 1) a
    ``[B, 1]`` integer action is an index (0), whose one-hot feature is 1."""
    obs = torch.randn(2, 5, 3)
    adv = make_transition_adversary(3, 4, velocity_dim=1, std=0.1)
    x = adv._action_features(torch.randn(2, 5, 2, dtype=torch.float64), obs)
    assert x.dtype == torch.float32
    idx = torch.randint(4, (2, 5), generator=torch.Generator().manual_seed(11))
    one_hot = torch.nn.functional.one_hot(idx, 4)
    assert torch.equal(adv._action_features(one_hot, obs), one_hot.float())
    # an index with its feature dim, [B, T, 1]
    assert torch.equal(adv._action_features(idx.unsqueeze(-1), obs), one_hot.float())
    two = make_transition_adversary(3, 2, velocity_dim=1, std=0.1)  # CartPole's two actions
    pair = torch.nn.functional.one_hot(idx % 2, 2)
    assert torch.equal(two._action_features(pair, obs), pair.float())
    single = make_transition_adversary(3, 1, velocity_dim=1, std=0.1)
    assert torch.equal(single._action_features(torch.zeros(6, 1, dtype=torch.long), torch.randn(6, 3)),
                       torch.ones(6, 1))


def test_integer_observations_are_read_as_floats():
    """An integer observation (a grid world's) gives the network input of the same values as floats."""
    from tensordict import TensorDict

    adv = make_transition_adversary(3, 2, velocity_dim=1, std=0.1)
    obs = torch.randint(-3, 4, (5, 3), generator=torch.Generator().manual_seed(12))
    action = torch.randn(5, 2)
    x = adv.network_input(TensorDict(observation=obs, action=action, batch_size=[5]))
    ref = adv.network_input(TensorDict(observation=obs.float(), action=action, batch_size=[5]))
    assert x.dtype == torch.float32 and torch.equal(x, ref)


# --- fourth run: network_input's broadcast and size checks, the nominal cells' dtype, thesis
# kernels, the noise source's per-rollout plan


def _perturbed_adversary(obs_dim=3, action_dim=2, *, ratio_mode="exact", normalizer=None, seed=13):
    adv = make_transition_adversary(obs_dim, action_dim, velocity_dim=2, std=0.1, ratio_mode=ratio_mode,
                                    normalizer=normalizer)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in adv.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=g))
    return adv


@pytest.mark.parametrize(
    "obs_batch, action_batch",
    [((4,), (1,)), ((1,), (3,)), ((3, 1), (3,)), ((3,), (3, 1)), ((2, 1), (1, 5))],
)
def test_network_input_broadcasts_observation_and_action_like_torch(obs_batch, action_batch):
    """Observation and action batch shapes that differ but broadcast (one action for many
    observations, or the reverse; ranks that differ): the input is both broadcast to
    ``torch.broadcast_shapes`` of the two, then concatenated."""
    from tensordict import TensorDict

    adv = _perturbed_adversary()
    g = torch.Generator().manual_seed(14)
    obs, action = torch.randn(*obs_batch, 3, generator=g), torch.randn(*action_batch, 2, generator=g)
    x = adv.network_input({"observation": obs, "action": action})
    batch = torch.broadcast_shapes(obs_batch, action_batch)
    ref = torch.cat([obs.expand(*batch, 3), action.expand(*batch, 2)], -1)
    assert x.shape == (*batch, 5) and torch.equal(x, ref)
    td = TensorDict(observation=obs.expand(*batch, 3), action=action.expand(*batch, 2), batch_size=batch)
    assert torch.equal(adv.logits({"observation": obs, "action": action}), adv.logits(td))


def _size_message(got, shape, expected, whose):
    return re.escape(
        f"'observation' has {got} features (shape {list(shape)}), but the adversary takes {expected} "
        f"({whose} input size): was it built for another env"
    )


@pytest.mark.parametrize("batch", [(6,), (2, 5), (2, 4)])
def test_a_wrong_size_observation_is_named_against_the_networks_input(batch):
    """Without a normalizer, an observation of 4 features for a network of 3 + 3 inputs is named
    with the size the network takes (6 - 3 action features), whatever the batch shape (the batch
    shapes [2, 5] and [2, 4] make a check that read another dimension than the features' pass)."""
    adv = make_transition_adversary(5, 3, velocity_dim=1, std=0.1)
    obs, action = torch.randn(*batch, 4), torch.randn(*batch, 3)
    with pytest.raises(ValueError, match="^" + _size_message(4, obs.shape, 5, "the network's")):
        adv.network_input({"observation": obs, "action": action})
    # the right size passes
    assert adv.network_input({"observation": torch.randn(*batch, 5), "action": action}).shape == (*batch, 8)


def test_a_wrong_size_observation_is_named_against_the_normalizers_input():
    from torchrl_tg.modules import ObservationNormalizer

    adv = make_transition_adversary(5, 3, velocity_dim=1, std=0.1, normalizer=ObservationNormalizer(5))
    obs = torch.randn(2, 4)
    with pytest.raises(ValueError, match="^" + _size_message(4, obs.shape, 5, "its normalizer's")):
        adv.network_input({"observation": obs, "action": torch.randn(2, 3)})


def test_nominal_cell_log_probs_in_the_dtype_asked_for():
    """``nominal_cell_log_probs(float64)``: the stored (float32) nominal logits' log-softmax taken
    in float64; the default keeps the stored dtype; the KL of float64 cell log-probs uses the
    float64 nominal ones."""
    adv = _perturbed_adversary()
    stored = adv.nominal_logits
    assert stored.dtype == torch.float32
    got = adv.nominal_cell_log_probs(torch.float64)
    assert got.dtype == torch.float64
    assert torch.equal(got, torch.log_softmax(stored.double(), -1))
    default = adv.nominal_cell_log_probs()
    assert default.dtype == torch.float32 and torch.equal(default, torch.log_softmax(stored, -1))
    x = torch.randn(7, 5, generator=torch.Generator().manual_seed(15), dtype=torch.float64)
    with torch.no_grad():
        log_w = adv.cell_log_probs(adv.logits_from_input(x.float()).double())
    nominal = torch.log_softmax(stored.double(), -1)
    ref = (log_w.exp() * (log_w - nominal)).sum((-1, -2)).unsqueeze(-1)
    with torch.no_grad():
        kl = adv.kl_from_cell_log_probs(log_w)
    assert kl.dtype == torch.float64 and float(kl.min()) > 1e-3
    torch.testing.assert_close(kl, ref, rtol=1e-14, atol=0)


def test_a_thesis_adversarys_kernel_is_in_thesis_mode():
    """``dist_from_logits`` of a thesis-mode adversary: its log-ratio is the thesis kernel's (not
    the exact mode's, which differs for the same logits and noise)."""
    adv = _perturbed_adversary(ratio_mode="thesis")
    logits = adv.logits_from_input(torch.randn(6, 5, generator=torch.Generator().manual_seed(16)))
    noise = 0.1 * torch.randn(6, 2, generator=torch.Generator().manual_seed(17))
    dist = adv.dist_from_logits(logits)
    thesis = SigmaPointKernel(logits, adv.nominal_logits, std=0.1, ratio_mode="thesis")
    exact = SigmaPointKernel(logits, adv.nominal_logits, std=0.1, ratio_mode="exact")
    assert torch.equal(dist.log_ratio(noise), thesis.log_ratio(noise))
    assert not torch.allclose(thesis.log_ratio(noise), exact.log_ratio(noise))


def test_forward_without_noise_writes_the_kernel_only():
    """A tensordict without the noise entry: the logits and the KL are written, no log-ratio."""
    from tensordict import TensorDict

    adv = _perturbed_adversary()
    td = TensorDict(observation=torch.randn(4, 3), action=torch.randn(4, 2), batch_size=[4])
    out = adv(td)
    keys = adv.tensor_keys
    assert keys.logits in out.keys(True) and keys.kl in out.keys(True)
    assert keys.log_ratio not in out.keys(True) and keys.log_prob not in out.keys(True)


def test_the_noise_source_uses_its_plan_while_frozen():
    """Within ``frozen()`` a call returns what the per-rollout plan returns (the fast path), and
    the usual draw when the plan declines (returns None) or outside it."""
    adv = _perturbed_adversary()
    source = adv.noise_source(torch.Generator().manual_seed(18))
    inputs = {"observation": torch.randn(4, 3), "action": torch.randn(4, 2)}
    sentinel = torch.full((4, 2), 7.0)
    calls = []

    def plan(x):
        calls.append(x)
        return sentinel

    source._plan = plan
    assert source(inputs) is sentinel and len(calls) == 1
    with torch.no_grad():
        assert source(inputs) is sentinel and len(calls) == 2
    assert all(x is inputs for x in calls)  # the step's own inputs, with and without gradients
    source._plan = lambda x: None
    out = source(inputs)
    assert out.shape == (4, 2) and not torch.equal(out, sentinel)


class _WidthlessNet(torch.nn.Module):
    """A network that states no input width (no ``in_features``): the adversary cannot check it."""

    def __init__(self, width, out):
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(width, out))

    def forward(self, x):
        return x @ self.weight


def test_a_network_without_an_input_width_is_not_checked():
    """With a network that states no input width, ``network_input`` returns the concatenation
    for any observation size (the network, not the adversary, then decides)."""
    from torchrl_tg.modules import TransitionAdversary

    adv = TransitionAdversary(_WidthlessNet(5, 9), std=0.1, velocity_dim=1)
    for obs_dim in (3, 4):
        obs, action = torch.randn(2, obs_dim), torch.randn(2, 2)
        x = adv.network_input({"observation": obs, "action": action})
        assert torch.equal(x, torch.cat([obs, action], -1))


def test_the_noise_source_reads_the_normalised_observation_when_given():
    """With ``normalized_observation_key``, the step's normalised observation is the network's input
    as it is (the actor's output, not normalised again): the draw equals the kernel's at that input
    from the same generator state, and differs from the draw at the raw observation normalised."""
    from torchrl_tg.modules import ObservationNormalizer

    norm = ObservationNormalizer(3)
    norm.update(torch.randn(100, 3, generator=torch.Generator().manual_seed(19)) * 2 + 1)
    adv = _perturbed_adversary(normalizer=norm)
    g = torch.Generator().manual_seed(20)
    obs, action = torch.randn(6, 3, generator=g), torch.randn(6, 2, generator=g)
    given = torch.randn(6, 3, generator=g)  # not norm.normalize(obs)
    inputs = {"observation": obs, "action": action, "observation_normalized": given}
    source = adv.noise_source(torch.Generator().manual_seed(21), normalized_observation_key="observation_normalized")
    plain = adv.noise_source(torch.Generator().manual_seed(21))
    with torch.no_grad():
        out, raw = source(inputs), plain(inputs)
        dist = adv.dist_from_logits(adv.logits_from_input(torch.cat([given, action], -1)))
        ref = dist.sample_from_uniforms(dist.draw_uniforms(dist.batch_shape, torch.Generator().manual_seed(21)))
    assert torch.equal(out, ref) and not torch.equal(out, raw)


# --- the per-rollout sampling plan (``_SamplingPlan``): where it is built, which steps it covers,
# and that a covered step is its own draw (a plan that declined every step would pass the tests
# that compare rollouts with and without plans, the usual path giving the same bits)


def _plan_source(*, k=9, std=0.01, dtype=torch.float32, generator=21, net=None):
    from torchrl_tg.modules import ObservationNormalizer, TransitionAdversary

    norm = ObservationNormalizer(4)
    norm.update(torch.randn(100, 4, generator=torch.Generator().manual_seed(22)) * 2 + 1)
    if net is None:
        adv = make_transition_adversary(4, 2, 3, std=std, num_sigma_points=k, normalizer=norm, hidden_sizes=(8,))
    else:
        adv = TransitionAdversary(net, std=std, num_sigma_points=k, velocity_dim=3, normalizer=norm)
    adv = adv.to(dtype)
    g = torch.Generator().manual_seed(23)
    with torch.no_grad():
        for p in adv.network.parameters():
            p.add_(0.5 * torch.randn(p.shape, generator=g, dtype=p.dtype))
    gen = torch.Generator().manual_seed(generator) if generator is not None else None
    return adv, adv.noise_source(gen, normalized_observation_key="observation_normalized")


def _plan_inputs(adv, n, dtype=torch.float32, seed=24):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 4, generator=g, dtype=dtype) * 3
    return {"observation": obs, "observation_normalized": adv.normalizer.normalize(obs).to(dtype),
            "action": torch.randn(n, 2, generator=g, dtype=dtype)}


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("shape", [(1,), (5,), (2, 3)])
def test_a_covered_step_is_the_plans_own_draw(dtype, shape):
    """The plan returns a draw (not ``None``) for a covered step, bitwise the usual path's from the
    same generator state, in the network's dtype, and leaves the generator where the usual path does;
    twice in a row (its reused uniform buffers), and for two batch shapes in turn."""
    from torchrl_tg.modules.adversary import _SamplingPlan

    adv, source = _plan_source(dtype=dtype)
    plan = _SamplingPlan.build(source)
    assert isinstance(plan, _SamplingPlan)
    g = torch.Generator().manual_seed(24)
    obs = torch.randn(*shape, 4, generator=g, dtype=dtype) * 3
    inputs = {"observation": obs, "observation_normalized": adv.normalizer.normalize(obs).to(dtype),
              "action": torch.randn(*shape, 2, generator=g, dtype=dtype)}
    for _ in range(2):
        for x in (inputs, _plan_inputs(adv, 7, dtype)):
            state = source.generator.get_state()
            with torch.no_grad():
                out = plan(x)
            after = source.generator.get_state()
            source.generator.set_state(state)
            ref = source(x)  # no plan: the usual path
            assert out is not None and out.dtype == dtype == ref.dtype and out.shape == ref.shape
            assert torch.equal(out, ref) and torch.equal(after, source.generator.get_state())
    assert float(out.std()) > 0


def test_the_plan_declines_the_steps_it_does_not_cover():
    """``None`` (the usual path) for a step without the normalised observation or the action, with
    another dtype (observation or action), with batch shapes that differ, or of another width; a
    covered step is drawn."""
    from torchrl_tg.modules.adversary import _SamplingPlan

    adv, source = _plan_source()
    plan = _SamplingPlan.build(source)
    x = _plan_inputs(adv, 3)
    with torch.no_grad():
        assert plan(x) is not None
        assert plan({k: v for k, v in x.items() if k != "observation_normalized"}) is None
        assert plan({k: v for k, v in x.items() if k != "action"}) is None
        assert plan({**x, "observation_normalized": x["observation_normalized"].double()}) is None
        assert plan({**x, "action": x["action"].double()}) is None
        assert plan({**x, "action": x["action"][:1]}) is None
        assert plan({**x, "observation_normalized": torch.randn(3, 5)}) is None


def test_the_plan_declines_a_network_of_another_output_width():
    """A network whose output is not ``D * K`` wide: the plan declines (the usual path then
    raises, as it would without the plan)."""
    from torchrl_tg.modules.adversary import _SamplingPlan

    _, source = _plan_source(net=torch.nn.Sequential(torch.nn.Linear(6, 8), torch.nn.Tanh(), torch.nn.Linear(8, 26)))
    plan = _SamplingPlan.build(source)
    assert plan is not None
    with torch.no_grad():
        assert plan(_plan_inputs(source.adversary, 3)) is None


def test_the_plan_is_built_only_where_it_reproduces_the_path():
    """Built for an exact-mode CPU MLP in float32 or float64 read from the normalised observation;
    not without a normalizer, for a network that is not a chain of linear layers and activations,
    with a forward hook, with parameters of two dtypes or in float16, or with cells whose nominal
    mass underflows (the torch path's case)."""
    from torchrl_tg.modules import TransitionAdversary
    from torchrl_tg.modules.adversary import AdversaryNoiseSource, _SamplingPlan

    assert _SamplingPlan.build(_plan_source()[1]) is not None
    assert _SamplingPlan.build(_plan_source(dtype=torch.float64)[1]) is not None
    bare = TransitionAdversary(torch.nn.Linear(6, 27), std=0.01, velocity_dim=3)
    assert _SamplingPlan.build(AdversaryNoiseSource(bare, normalized_observation_key="observation_normalized")) is None
    _, other = _plan_source(net=torch.nn.Sequential(torch.nn.Linear(6, 27), torch.nn.LayerNorm(27)))
    assert _SamplingPlan.build(other) is None
    adv, hooked = _plan_source()
    handle = adv.network[0].register_forward_hook(lambda m, i, o: None)
    assert _SamplingPlan.build(hooked) is None
    handle.remove()
    assert _SamplingPlan.build(hooked) is not None
    with torch.no_grad():
        adv.network[-1].double()
    assert _SamplingPlan.build(hooked) is None
    assert _SamplingPlan.build(_plan_source(dtype=torch.float16)[1]) is None
    assert _SamplingPlan.build(_plan_source(k=101, std=0.1)[1]) is None


def test_the_plan_is_not_built_off_the_cpu_or_without_a_last_linear_layer():
    """Parameters off the CPU (``meta`` stands in for an accelerator), or a network whose last
    layer is an activation (no output dtype to read): no plan."""
    from torchrl_tg.modules.adversary import _SamplingPlan

    adv, source = _plan_source()
    adv.network.to("meta")
    assert _SamplingPlan.build(source) is None
    net = torch.nn.Sequential(torch.nn.Linear(6, 27), torch.nn.Tanh())
    assert _SamplingPlan.build(_plan_source(net=net)[1]) is None


def test_the_plans_cells_come_from_the_float64_cdf(monkeypatch):
    """As the usual path (``log_softmax`` of the logits cast to float64), the plan selects the cells
    from a float64 cumulative distribution for a float32 network."""
    import torchrl_tg.modules.adversary as adversary_module

    adv, source = _plan_source()
    plan = adversary_module._SamplingPlan.build(source)
    seen = []
    real = adversary_module.select_cells_cpu

    def spy(cdf, u, k):
        seen.append(cdf.dtype)
        return real(cdf, u, k)

    monkeypatch.setattr(adversary_module, "select_cells_cpu", spy)
    with torch.no_grad():
        assert plan(_plan_inputs(adv, 4)) is not None
    assert seen == [np.float64]


def test_the_plan_reuses_its_uniform_buffers_and_returns_no_alias():
    """One pair of uniform buffers per batch shape, kept across calls; the returned draw shares no
    memory with them (a later call does not change an earlier draw)."""
    from torchrl_tg.modules.adversary import _SamplingPlan

    adv, source = _plan_source()
    plan = _SamplingPlan.build(source)
    with torch.no_grad():
        first = plan(_plan_inputs(adv, 4))
        kept = first.clone()
        both = plan._uniforms[(4, 3)][0]
        second = plan(_plan_inputs(adv, 4, seed=25))
        assert plan._uniforms[(4, 3)][0] is both and list(plan._uniforms) == [(4, 3)]
        plan(_plan_inputs(adv, 2))
    assert list(plan._uniforms) == [(4, 3), (2, 3)]
    assert torch.equal(first, kept) and not torch.equal(first, second)
    assert first.untyped_storage().data_ptr() != both.untyped_storage().data_ptr()


def test_the_plan_tables_are_the_cpus_under_another_default_device():
    """A plan built while the default device is another (``meta``) still draws on the CPU tables:
    the same draw as the usual path."""
    from torchrl_tg.modules.adversary import _SamplingPlan
    from torchrl_tg.modules.sigma_points import _cell_tables

    adv, source = _plan_source()
    _cell_tables.cache_clear()
    with torch.device("meta"):
        plan = _SamplingPlan.build(source)
    x = _plan_inputs(adv, 4)
    state = source.generator.get_state()
    with torch.no_grad():
        out = plan(x)
    source.generator.set_state(state)
    assert torch.equal(out, source(x))


def test_an_observation_as_wide_as_the_network_plus_the_action_is_named():
    """An observation of 11 features for a network of 5 + 3 inputs (11 = 8 + 3: a check that
    compared the observation minus the action features with the width would pass it)."""
    adv = make_transition_adversary(5, 3, velocity_dim=1, std=0.1)
    obs = torch.randn(2, 11)
    with pytest.raises(ValueError, match="^" + _size_message(11, obs.shape, 5, "the network's")):
        adv.network_input({"observation": obs, "action": torch.randn(2, 3)})
